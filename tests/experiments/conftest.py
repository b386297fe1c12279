"""Small fixtures for the Table-1 experiments: a tiny DBN shaped like the navigation model and
sticky synthetic runs over its observed variables."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dbnlab.model.dbn import DBN, Variable


def tiny_template() -> DBN:
    """Two roots (parameters), three targets, one hidden variable of 3 states."""
    variables = [
        Variable("p1", ("lo", "hi")),
        Variable("p2", ("a", "b", "c")),
        Variable("h", ("0", "1", "2"), hidden=True),
        Variable("x", ("q0", "q1", "q2")),
        Variable("y", ("q0", "q1")),
        Variable("z", ("s0", "s1", "s2", "s3")),
    ]
    parents = {
        "h": [("h", 1), ("p1", 0)],
        "x": [("h", 0), ("x", 1)],
        "y": [("h", 0), ("p2", 0)],
        "z": [("h", 0), ("x", 1), ("z", 1)],
    }
    return DBN(variables, parents)


def sticky_runs(model: DBN, n_runs: int, length: tuple[int, int], *, rng: np.random.Generator,
                stay: float = 0.8) -> pd.DataFrame:
    """Runs where every observed variable keeps its value with probability ``stay`` and is
    redrawn uniformly otherwise; lengths uniform in ``length``."""
    frames = []
    for r in range(n_runs):
        n = int(rng.integers(length[0], length[1] + 1))
        cols: dict[str, object] = {"run": np.full(n, f"run{r:03d}", dtype=object)}
        for name in model.observed:
            states = np.array(model.states(name), dtype=object)
            codes = np.empty(n, dtype=np.int64)
            codes[0] = rng.integers(len(states))
            redraw = rng.random(n) > stay
            fresh = rng.integers(len(states), size=n)
            for t in range(1, n):
                codes[t] = fresh[t] if redraw[t] else codes[t - 1]
            cols[name] = states[codes]
        frames.append(pd.DataFrame(cols))
    return pd.DataFrame(pd.concat(frames, ignore_index=True))


@pytest.fixture
def template() -> DBN:
    return tiny_template()


@pytest.fixture
def sticky_data(template) -> pd.DataFrame:
    return sticky_runs(template, 12, (15, 30), rng=np.random.default_rng(3))


@pytest.fixture
def make_sticky():
    """The :func:`sticky_runs` generator."""
    return sticky_runs
