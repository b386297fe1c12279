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


def _fixed_cv(variables: tuple[str, ...], correct: dict[str, list[int]], counted: list[int],
              n_runs: int = 20) -> CVResult:
    """Every run with the same counts per variable (``correct[p][j]`` of ``counted[j]``)."""
    cnt = np.tile(np.asarray(counted), (n_runs, 1))
    cor = {p: np.tile(np.asarray(c), (n_runs, 1)) for p, c in correct.items()}
    return CVResult(variables, np.array([f"r{i}" for i in range(n_runs)], dtype=object),
                    np.arange(n_runs) % 5, cor, cnt, {p: np.ones(5) for p in correct},
                    {p: [] for p in correct})


def test_rows_follow_the_paper_order_with_unknown_variables_last():
    rng = np.random.default_rng(4)
    variables = ("dbn_only_var", "v", "cluttering", "adequacy")
    counted = rng.integers(20, 60, size=(10, 4))
    correct = {p: rng.binomial(counted, q) for p, q in
               (("same_as_before", 0.5), ("dbn", 0.7), ("history", 0.6))}
    cv = CVResult(variables, np.array([f"r{i}" for i in range(10)], dtype=object),
                  np.arange(10) % 5, correct, counted, {}, {})
    table = build_table1(cv, rng=np.random.default_rng(0), n_boot=100)
    assert table["variable"].tolist() == ["cluttering", "v", "adequacy", "dbn_only_var", MEAN_ROW]
    for i, v in enumerate(table["variable"].iloc[:-1]):
        j = variables.index(v)
        pct = {p: 100.0 * c[:, j].sum() / counted[:, j].sum() for p, c in correct.items()}
        assert table.loc[i, "same_as_before_pct"] == pytest.approx(pct["same_as_before"])
        assert table.loc[i, "dbn_pct"] == pytest.approx(pct["dbn"])
        assert table.loc[i, "history_pct"] == pytest.approx(pct["history"])
        assert table.loc[i, "improvement"] == pytest.approx(pct["dbn"] - pct["same_as_before"])
    extra = table.iloc[3]
    assert extra["paper_variable"] == "" and np.isnan(extra["paper_dbn_pct"])
    assert table.iloc[0]["paper_dbn_pct"] == PAPER_TABLE1["cluttering"][2]


def test_every_predictor_is_bootstrapped_on_the_same_draws_at_the_given_level(cv):
    cv.correct["copy_of_dbn"] = cv.correct["dbn"].copy()
    wide = build_table1(cv, rng=np.random.default_rng(7), n_boot=200)
    np.testing.assert_array_equal(wide["copy_of_dbn_low"], wide["dbn_low"])
    np.testing.assert_array_equal(wide["copy_of_dbn_high"], wide["dbn_high"])
    narrow = build_table1(cv, rng=np.random.default_rng(7), n_boot=200, level=0.5)
    for p in ("dbn", "same_as_before", "classifier"):
        assert np.all(narrow[f"{p}_low"] >= wide[f"{p}_low"] - 1e-9)
        assert np.all(narrow[f"{p}_high"] <= wide[f"{p}_high"] + 1e-9)
        assert np.any(narrow[f"{p}_high"] - narrow[f"{p}_low"]
                      < wide[f"{p}_high"] - wide[f"{p}_low"] - 1e-9)
    assert np.all(narrow["improvement_high"] - narrow["improvement_low"]
                  <= wide["improvement_high"] - wide["improvement_low"] + 1e-9)


def test_mean_row_carries_the_means_of_the_papers_columns(cv):
    mean = build_table1(cv, rng=np.random.default_rng(0), n_boot=20).iloc[-1]
    assert mean["paper_same_as_before_pct"] == pytest.approx(908.0 / 14)
    assert mean["paper_dbn_pct"] == pytest.approx(1113.1 / 14)
    assert mean["paper_variable"] == MEAN_ROW


@pytest.fixture
def edge_cv():
    """``a``: the DBN ties same-as-before and so does ``no_hidden``; ``b``: ``no_hidden`` ties
    the DBN; ``c``: the DBN beats same-as-before by one step of one run; ``d``: ``classifier``
    beats the DBN (and counts more steps)."""
    correct = {
        "same_as_before": [30, 30, 30, 36],
        "dbn": [30, 40, 30, 48],
        "no_hidden": [30, 40, 20, 24],
        "classifier": [25, 10, 20, 54],
    }
    cv = _fixed_cv(("a", "b", "c", "d"), correct, [50, 50, 50, 60])
    cv.correct["dbn"][0, 2] += 1
    return cv


def test_ties_are_neither_wins_nor_losses(edge_cv):
    table = build_table1(edge_cv, rng=np.random.default_rng(1), n_boot=400).set_index("variable")
    assert table.loc["a", "improvement"] == 0.0
    assert table.loc["c", "improvement"] > 0 and table.loc["c", "improvement_low"] == 0.0
    assert table.loc["a", "best_other"] == "same_as_before"
    assert table.loc["c", "best_other"] == "same_as_before"
    assert table.loc["b", "best_other"] == "no_hidden"
    assert table.loc["d", "best_other"] == "classifier"
    lines = verdict(table.reset_index())
    assert lines[1] == "the DBN does not beat same-as-before on: a (+0.00)."
    assert lines[2] == ("On a, no predictor beats same-as-before (the best other one, "
                        "DBN without hidden variables: 60.00 % against 60.00 %).")
    assert lines[3] == "Improvement whose 95 % interval includes zero: c."
    assert lines[4:] == ["On d, classifier per variable beats the DBN: 90.00 % against 80.00 %."]


def test_metrics_count_wins_folds_and_scored_steps(edge_cv):
    table = build_table1(edge_cv, rng=np.random.default_rng(1), n_boot=50)
    m = metrics(table, edge_cv)
    assert m["dbn_beats_same_as_before_on"] == 3 and m["n_variables"] == 4
    assert m["baselines_beating_dbn"] == {"d": "classifier"}
    assert m["n_runs"] == 20 and m["n_folds"] == 5
    assert m["scored_steps"] == 20 * 60
    assert set(m["improvement"]) == {"a", "b", "c", "d"}
    assert m["improvement"]["b"] == pytest.approx(20.0)


def test_headroom_names_the_best_other_predictor():
    cv = _fixed_cv(("a",), {"same_as_before": [30], "dbn": [25], "no_hidden": [35],
                            "classifier": [40]}, [50])
    text = "\n".join(verdict(build_table1(cv, rng=np.random.default_rng(0), n_boot=20)))
    assert "On a, classifier per variable beats same-as-before (80.00 % against 60.00 %)" in text


def test_a_baseline_better_on_average_is_named_on_the_mean_row():
    cv = _fixed_cv(("a", "b"), {"same_as_before": [30, 30], "dbn": [40, 20],
                                "history": [35, 30]}, [50, 50])
    table = build_table1(cv, rng=np.random.default_rng(0), n_boot=20)
    text = "\n".join(verdict(table))
    assert "On mean, boosted trees on recent history beats the DBN: 65.00 % against 60.00 %." in text
    assert metrics(table, cv)["baselines_beating_dbn"] == {"b": "same_as_before", MEAN_ROW: "history"}


def test_change_verdict_leaves_out_persistence_and_names_the_lowest_loss(cv):
    from dbnlab.experiments.table1 import change_table

    cv.changed_counted = np.maximum(cv.counted // 5, 1)
    cv.changed_correct = {p: np.minimum(c, cv.changed_counted) // 2 for p, c in cv.correct.items()}
    cv.changed_correct["same_as_before"][:] = 0
    cv.log_prob = {"dbn": -0.5 * cv.counted.astype(float), "no_hidden": -0.3 * cv.counted.astype(float)}
    changes = change_table(cv)
    lines = verdict(build_table1(cv, rng=np.random.default_rng(0), n_boot=20), changes=changes)
    share = [s for s in lines if s.startswith("Values change at")][0]
    assert "same as before" not in share.split("right: ")[1]
    assert "DBN (hidden variables, EM)" in share and "classifier per variable" in share
    assert lines[-1].endswith("best: DBN without hidden variables.")


def test_change_table_rows_follow_the_paper_order():
    from dbnlab.experiments.table1 import change_table

    variables = ("dbn_only_var", "v", "cluttering")
    counted = np.array([[40, 50, 60], [20, 30, 40]])
    cv = CVResult(variables, np.array(["r0", "r1"], dtype=object), np.array([0, 1]),
                  {"same_as_before": counted // 2, "dbn": counted // 4}, counted, {}, {},
                  changed_correct={"same_as_before": np.zeros((2, 3), int),
                                   "dbn": np.array([[1, 2, 3], [1, 2, 3]])},
                  changed_counted=np.array([[6, 10, 20], [6, 10, 20]]),
                  log_prob={"dbn": -np.array([[60.0, 40.0, 10.0], [60.0, 40.0, 10.0]])})
    table = change_table(cv).set_index("variable")
    assert table.index.tolist() == ["cluttering", "v", "dbn_only_var", MEAN_ROW]
    assert table["changed_pct"].tolist()[:3] == pytest.approx([40.0, 25.0, 20.0])
    assert table["dbn_change_pct"].tolist()[:3] == pytest.approx([15.0, 20.0, 2 / 12 * 100])
    assert table["dbn_nats"].tolist()[:3] == pytest.approx([0.2, 1.0, 2.0])
    assert table.loc[MEAN_ROW, "dbn_nats"] == pytest.approx(3.2 / 3)
    m = metrics(build_table1(cv, rng=np.random.default_rng(0), n_boot=20), cv, change_table(cv))
    assert m["mean_changed_pct"] == pytest.approx(85 / 3)
    assert m["mean_change_accuracy_pct"] == pytest.approx(
        {"same_as_before": 0.0, "dbn": (15 + 20 + 100 / 6) / 3})


def test_verdict_and_metrics_report_the_mean_row(cv):
    table = build_table1(cv, rng=np.random.default_rng(2), n_boot=200)
    mean = table.iloc[-1]
    assert mean["improvement_low"] < mean["improvement_high"] - 0.1
    assert verdict(table)[0] == (
        f"Mean improvement of the DBN over same-as-before: {mean['improvement']:+.1f} points "
        f"(95 % interval {mean['improvement_low']:+.1f} to {mean['improvement_high']:+.1f}); "
        "the paper: +14.4.")
    m = metrics(table, cv)
    assert (m["mean_improvement"], m["mean_improvement_low"], m["mean_improvement_high"]) == (
        mean["improvement"], mean["improvement_low"], mean["improvement_high"])
    assert (m["mean_dbn_pct"], m["mean_same_as_before_pct"]) == (mean["dbn_pct"], mean["same_as_before_pct"])


def test_verdict_when_the_dbn_wins_everywhere():
    cv = _fixed_cv(("a", "b"), {"same_as_before": [30, 30], "dbn": [40, 45], "history": [35, 40]},
                   [50, 50])
    lines = verdict(build_table1(cv, rng=np.random.default_rng(0), n_boot=20))
    assert lines[1:] == ["the DBN beats same-as-before on all 2 variables.",
                         "No baseline beats the DBN on any variable."]
