"""The parent screen: cross-validated counting from the previous value and one extra parent."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dbnlab.errors import DataError
from dbnlab.experiments.screen import parent_screen
from dbnlab.model.dbn import DBN, Variable


def _data(rng: np.random.Generator, n_runs: int = 12, length: int = 40) -> pd.DataFrame:
    """``p`` a root parameter, ``z`` random, ``y[t] = z[t-1]``, ``u[t] = p[t]``, ``w`` persistent
    noise that changes at random (no parent can predict it)."""
    frames = []
    for r in range(n_runs):
        z = rng.integers(0, 3, size=length)
        p = rng.integers(0, 2, size=length)
        y = np.r_[0, z[:-1]]
        w = np.maximum.accumulate(np.where(rng.random(length) < 0.2, np.arange(length), 0)) % 2
        frames.append(pd.DataFrame({"run": f"r{r}", "p": p, "z": z, "y": y, "u": p, "w": w}))
    return pd.concat(frames, ignore_index=True)


def _model() -> DBN:
    variables = [Variable("p", ("0", "1")), Variable("z", ("0", "1", "2")), Variable("y", ("0", "1", "2")),
                 Variable("u", ("0", "1")), Variable("w", ("0", "1"))]
    parents = {"p": [], "z": [("z", 1)], "y": [("y", 1)], "u": [("u", 1)], "w": [("w", 1)]}
    return DBN(variables, parents)


def test_screen_finds_the_parent_that_determines_a_variable():
    data = _data(np.random.default_rng(3)).astype({c: str for c in ("p", "z", "y", "u", "w")})
    table = parent_screen(data, _model(), n_folds=4, seed=1).set_index("variable")
    assert list(table.index) == ["z", "y", "u", "w"]  # the root p is not a target
    assert table.loc["y", "parent_1"] == "z[t-1]"
    assert table.loc["y", "parent_1_pct"] == pytest.approx(100.0)
    assert table.loc["u", "parent_1"] == "p[t]"  # a root enters at t
    assert table.loc["u", "parent_1_pct"] == pytest.approx(100.0)
    assert table.loc["y", "same_as_before_pct"] < 50.0
    # persistence at 80 %: nothing predicts w's changes, counting from w[t-1] is persistence
    assert table.loc["w", "own_previous_pct"] == pytest.approx(table.loc["w", "same_as_before_pct"])
    assert abs(table.loc["w", "gain"]) < 3.0


def test_screen_needs_runs_and_columns():
    data = _data(np.random.default_rng(0)).astype(str)
    with pytest.raises(DataError, match="'run' column"):
        parent_screen(data.drop(columns="run"), _model())
    with pytest.raises(DataError, match="'y'"):
        parent_screen(data.drop(columns="y"), _model())
