"""Table 1 from cross-validated counts: columns, the mean row, intervals, the paper beside."""

from __future__ import annotations

import numpy as np
import pytest

from dbnlab.experiments.crossval import CVResult
from dbnlab.experiments.table1 import (
    MEAN_ROW,
    PAPER_MEAN_IMPROVEMENT,
    PAPER_TABLE1,
    build_table1,
    metrics,
    plot_table1,
    verdict,
)

REQUIRED = ["variable", "same_as_before_pct", "dbn_pct", "improvement"]


def _cv(rates: dict[str, list[float]], n_runs: int = 20, seed: int = 0) -> CVResult:
    rng = np.random.default_rng(seed)
    variables = tuple(PAPER_TABLE1)
    counted = rng.integers(30, 80, size=(n_runs, len(variables)))
    correct = {p: rng.binomial(counted, np.asarray(r)) for p, r in rates.items()}
    fold = np.arange(n_runs) % 5
    return CVResult(variables, np.array([f"r{i}" for i in range(n_runs)], dtype=object), fold,
                    correct, counted, {p: np.ones(5) for p in rates}, {p: [] for p in rates})


@pytest.fixture
def cv():
    v = len(PAPER_TABLE1)
    return _cv({
        "same_as_before": [0.6] * v,
        "dbn": [0.75] * (v - 1) + [0.55],
        "no_hidden": [0.7] * v,
        "classifier": [0.7] * (v - 2) + [0.95, 0.7],
    })


def test_table_has_required_columns_and_mean_row(cv):
    table = build_table1(cv, rng=np.random.default_rng(2), n_boot=300)
    for col in REQUIRED:
        assert col in table.columns
    for p in ("no_hidden", "classifier"):
        assert f"{p}_pct" in table.columns and f"{p}_low" in table.columns
    for col in ("paper_same_as_before_pct", "paper_dbn_pct", "paper_improvement"):
        assert col in table.columns
    assert table["variable"].tolist() == [*PAPER_TABLE1, MEAN_ROW]
    body = table.iloc[:-1]
    mean = table.iloc[-1]
    assert mean["dbn_pct"] == pytest.approx(body["dbn_pct"].mean())
    assert mean["improvement"] == pytest.approx(body["improvement"].mean())
    np.testing.assert_allclose(table["improvement"], table["dbn_pct"] - table["same_as_before_pct"])
    assert mean["paper_improvement"] == PAPER_MEAN_IMPROVEMENT
    assert body["paper_dbn_pct"].tolist() == [r[2] for r in PAPER_TABLE1.values()]


def test_intervals_contain_point_estimates(cv):
    table = build_table1(cv, rng=np.random.default_rng(2), n_boot=300)
    for p in ("same_as_before", "dbn", "no_hidden", "classifier"):
        assert np.all(table[f"{p}_low"] <= table[f"{p}_pct"] + 1e-9)
        assert np.all(table[f"{p}_pct"] <= table[f"{p}_high"] + 1e-9)
    assert np.all(table["improvement_low"] <= table["improvement"] + 1e-9)
    assert np.all(table["improvement"] <= table["improvement_high"] + 1e-9)


def test_verdict_names_where_baselines_win(cv):
    table = build_table1(cv, rng=np.random.default_rng(2), n_boot=200)
    lines = verdict(table)
    assert len(verdict(table, changes=None)) == len(lines)
    text = "\n".join(lines)
    assert "adequacy" in text and "does not beat same-as-before" in text
    assert "On strategy, classifier per variable beats the DBN" in text
    assert "adequacy (" in text
    assert f"{PAPER_MEAN_IMPROVEMENT:+.1f}" in lines[0]
    m = metrics(table, cv)
    assert m["baselines_beating_dbn"]["strategy"] == "classifier"
    assert m["dbn_beats_same_as_before_on"] == len(PAPER_TABLE1) - 1
    assert set(m["dbn_pct"]) == {*PAPER_TABLE1, MEAN_ROW}


def test_verdict_tells_missed_headroom_from_none():
    v = len(PAPER_TABLE1)
    cv = _cv({
        "same_as_before": [0.9] * v,
        "dbn": [0.95] * (v - 2) + [0.85, 0.85],
        "history": [0.95] * (v - 2) + [0.97, 0.8],
    })
    table = build_table1(cv, rng=np.random.default_rng(2), n_boot=100)
    text = "\n".join(verdict(table))
    last, second = list(PAPER_TABLE1)[-1], list(PAPER_TABLE1)[-2]
    assert f"On {second}, boosted trees on recent history beats same-as-before" in text
    assert "the data allow a better forecast than the DBN makes" in text
    assert f"On {last}, no predictor beats same-as-before (the best other one, boosted trees" in text


def test_plot(cv):
    import matplotlib

    matplotlib.use("Agg")
    table = build_table1(cv, rng=np.random.default_rng(2), n_boot=100)
    fig = plot_table1(table)
    assert len(fig.axes) == 1


def test_change_table_has_a_mean_row(cv):
    v = len(PAPER_TABLE1)
    cv.changed_counted = np.maximum(cv.counted // 5, 1)
    cv.changed_correct = {p: np.minimum(c, cv.changed_counted) // 2 for p, c in cv.correct.items()}
    cv.changed_correct["same_as_before"][:] = 0
    cv.log_prob = {"dbn": -0.5 * cv.counted.astype(float)}
    from dbnlab.experiments.table1 import change_table

    table = change_table(cv)
    assert table["variable"].tolist() == [*PAPER_TABLE1, MEAN_ROW]
    assert np.all(table["same_as_before_change_pct"] == 0)
    np.testing.assert_allclose(table["dbn_nats"], 0.5)
    assert table.iloc[-1]["changed_pct"] == pytest.approx(table.iloc[:v]["changed_pct"].mean())
    m = metrics(build_table1(cv, rng=np.random.default_rng(0), n_boot=50), cv, table)
    assert m["mean_nats_per_step"] == {"dbn": pytest.approx(0.5)}
    text = "\n".join(verdict(build_table1(cv, rng=np.random.default_rng(0), n_boot=50),
                             changes=table))
    assert "same-as-before is always wrong" in text and "nats per step" in text
