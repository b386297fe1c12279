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


def _screen_by_hand(data: pd.DataFrame, model: DBN, n_folds: int, seed: int) -> dict:
    """``{target: (same_as_before, own, {parent: pct})}`` by plain loops over the rows."""
    from collections import Counter

    from dbnlab.experiments.crossval import make_folds

    code = {v: [model.states(v).index(s) if isinstance(s, str) else -1 for s in data[v]]
            for v in model.observed}
    runs = data["run"].tolist()
    prev = {v: [c[i - 1] if i and runs[i - 1] == runs[i] else -1 for i in range(len(c))]
            for v, c in code.items()}
    fold_of = {r: k for k, f in enumerate(make_folds(pd.unique(data["run"]), n_folds, seed=seed))
               for r in f}
    roots = set(model.roots)
    out = {}
    for x in (v for v in model.observed if v not in roots):
        rows = [i for i in range(len(runs)) if code[x][i] >= 0 and prev[x][i] >= 0]
        sab = 100.0 * sum(code[x][i] == prev[x][i] for i in rows) / len(rows)
        contexts = {"own": [prev[x]]}
        for z in model.observed:
            if z != x:
                name = f"{z}[t]" if z in roots else f"{z}[t-1]"
                contexts[name] = [prev[x], code[z] if z in roots else prev[z]]
        pct = {}
        for name, cols in contexts.items():
            hits = 0
            for k in range(n_folds):
                seen: dict = {}
                for i in rows:
                    if fold_of[runs[i]] != k:
                        seen.setdefault(tuple(c[i] for c in cols), Counter())[code[x][i]] += 1
                for i in rows:
                    if fold_of[runs[i]] == k:
                        c = seen.get(tuple(col[i] for col in cols))
                        guess = min(c, key=lambda s: (-c[s], s)) if c else prev[x][i]
                        hits += guess == code[x][i]
            pct[name] = 100.0 * hits / len(rows)
        own = pct.pop("own")
        out[x] = (sab, own, pct)
    return out


def _noisy(rng: np.random.Generator) -> pd.DataFrame:
    """Few short runs of loosely linked values with holes: contexts unseen in training, missing
    values in the contexts."""
    data = _data(rng, n_runs=7, length=14).astype(object)
    for c in ("z", "y", "u", "w"):
        flip = rng.random(len(data)) < 0.3
        data.loc[flip, c] = rng.integers(0, 2, size=int(flip.sum()))
        data.loc[rng.random(len(data)) < 0.1, c] = None
    return data.apply(lambda s: s.map(lambda v: v if v is None else str(v)) if s.name != "run" else s)


@pytest.mark.parametrize("seed", [1, 2])
def test_screen_agrees_with_counting_by_hand(seed):
    data = _noisy(np.random.default_rng(11))
    model = _model()
    table = parent_screen(data, model, n_folds=3, seed=seed, top=4).set_index("variable")
    want = _screen_by_hand(data, model, 3, seed)
    assert list(table.index) == list(want)
    for x, (sab, own, pct) in want.items():
        row = table.loc[x]
        assert row["same_as_before_pct"] == pytest.approx(sab)
        assert row["own_previous_pct"] == pytest.approx(own)
        ranked = sorted(pct, key=lambda p: (-pct[p], p))
        assert [row[f"parent_{i}"] for i in range(1, 5)] == ranked
        assert [row[f"parent_{i}_pct"] for i in range(1, 5)] == pytest.approx([pct[p] for p in ranked])
        assert row["gain"] == pytest.approx(max(own, *pct.values()) - sab)


def test_an_unseen_context_falls_back_to_the_previous_value():
    """Two runs, one per fold: ``z`` always changes; every other variable is constant and
    different in each run, so no (z[t-1], parent) context of one run is seen in the other."""
    z = ["0", "1", "0", "1", "0", "1", "0", "1", "0", "1", "2", "0", "1", "0", "1"]
    run = ["a"] * 8 + ["b"] * 7
    other = ["0"] * 8 + ["1"] * 7
    data = pd.DataFrame({"run": run, "p": other, "z": z, "y": other, "u": other, "w": other})
    row = parent_screen(data, _model(), n_folds=2, seed=0).set_index("variable").loc["z"]
    # run a from b: 0 -> 1, 1 -> 0 (tie 2/0 goes to the first state): 7 right; run b from a:
    # 1 -> 2 missed, 2 unseen so 2 -> 0 guessed 2 and missed, the other 4 right
    assert row["own_previous_pct"] == pytest.approx(100 * 11 / 13)
    assert row["same_as_before_pct"] == 0.0
    assert [row[f"parent_{i}_pct"] for i in (1, 2, 3)] == [0.0, 0.0, 0.0]
    assert "parent_4" not in row.index
    assert row["gain"] == pytest.approx(100 * 11 / 13)


def test_a_fold_with_nothing_to_score_is_skipped():
    w = [None] * 6 + ["0", "0", "1", "1", "1", "0"]
    run = ["a"] * 6 + ["b"] * 6
    const = ["0"] * 12
    data = pd.DataFrame({"run": run, "p": const, "z": const, "y": [None] * 12, "u": const, "w": w})
    table = parent_screen(data, _model(), n_folds=2, seed=0).set_index("variable")
    # run b is scored from nothing learned: every context is unseen, the guess is w[t-1]
    assert table.loc["w", "own_previous_pct"] == pytest.approx(60.0)
    assert table.loc["w", "same_as_before_pct"] == pytest.approx(60.0)
    assert np.isnan(table.loc["y", "same_as_before_pct"]) and np.isnan(table.loc["y", "own_previous_pct"])
