"""The model's projected risk beside measured failure (dbnlab.decision.calibration)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dbnlab.decision.behaviors import wilson_interval
from dbnlab.decision.calibration import (
    calibration_summary,
    decision_calibration,
    plot_calibration,
    reliability,
    static_calibration,
)
from dbnlab.errors import DataError
from dbnlab.model.dbn import DBN, Variable

STATUS = ("begin", "normal", "end", "fail")
SPEEDS = (0.3, 0.6, 0.9)
P_END = (0.02, 0.05, 0.1)
P_FAIL = (0.002, 0.01, 0.05)
HORIZON = 60


def speed_model() -> DBN:
    """A control ``max_v`` (3 numeric levels), a second control ``linearity`` that acts on
    nothing, and the mission status: from begin/normal it ends with ``P_END[v]`` and fails with
    ``P_FAIL[v]`` per step; every navigation starts in ``begin``."""
    speed = Variable("max_v", tuple(str(s) for s in SPEEDS))
    lin = Variable("linearity", ("0.5", "2.5"))
    status = Variable("mission_status", STATUS)
    adequacy = Variable("adequacy", ("good", "aggressive", "shy"))
    parents = {"mission_status": [("max_v", 0), ("mission_status", 1)], "adequacy": [("max_v", 0)]}
    st = np.zeros((3, 4, 4))
    for s in range(3):
        for prev in range(4):
            st[s, prev] = np.eye(4)[prev] if prev >= 2 else [0.0, 1 - P_END[s] - P_FAIL[s], P_END[s], P_FAIL[s]]
    ad = np.array([[0.9, 0.05, 0.05], [0.5, 0.45, 0.05], [0.1, 0.85, 0.05]])
    model = DBN([speed, lin, status, adequacy], parents,
                transition={"mission_status": st, "adequacy": ad},
                initial={"mission_status": np.tile(np.eye(4)[0], (3, 1)), "adequacy": np.ones((3, 3)) / 3})
    model.confidence_counts_ = {n: model.transition[n] * 100.0 for n in model.names}
    return model


def exact_fail(s: int, horizon: int = HORIZON) -> float:
    """P(fail within the horizon) from begin with per-step end and fail probabilities."""
    e, f = P_END[s], P_FAIL[s]
    return f / (e + f) * (1.0 - (1.0 - e - f) ** horizon)


def sweep_frame(order=None) -> pd.DataFrame:
    rows = [{"max_v": v, "linearity": lin, "runs": 10, "success_pct": 100 - 10 * k}
            for k, v in enumerate(SPEEDS) for lin in (0.5, 2.5)]
    df = pd.DataFrame(rows)
    return df if order is None else df.iloc[order].reset_index(drop=True)


SETTINGS = {"horizon": HORIZON, "n_belief": 50}


def test_projected_failure_matches_the_exact_probability():
    out = static_calibration(speed_model(), sweep_frame(), rng=np.random.default_rng(0), n_particles=4000,
                             settings=SETTINGS)
    for _, row in out.iterrows():
        p = exact_fail(SPEEDS.index(row["max_v"]))
        se = np.sqrt(p * (1 - p) / 4000)
        assert abs(row["projected_fail_pct"] / 100 - p) < 4 * se + 1e-9, (row.to_dict(), p)
    # fail + end <= 1, and an unfinished particle is a failed one or one still going
    assert (out["projected_unfinished_pct"] >= out["projected_fail_pct"] - 1e-9).all()
    for _, row in out.iterrows():
        s = SPEEDS.index(row["max_v"])
        e, f = P_END[s], P_FAIL[s]
        p = 1.0 - e / (e + f) * (1.0 - (1.0 - e - f) ** HORIZON)
        se = np.sqrt(p * (1 - p) / 4000)
        assert abs(row["projected_unfinished_pct"] / 100 - p) < 4 * se + 1e-9, (row.to_dict(), p)
    # the control that acts on nothing: the same numbers for both of its levels
    g = out.groupby("max_v")["projected_fail_pct"].agg(["min", "max"])
    assert (g["min"] == g["max"]).all()
    assert out["measured_fail_pct"].tolist() == [0, 0, 10, 10, 20, 20]


def test_rows_keep_their_own_set_whatever_the_order():
    order = [5, 2, 0, 4, 1, 3]
    a = static_calibration(speed_model(), sweep_frame(), rng=np.random.default_rng(3), n_particles=500,
                           settings=SETTINGS)
    b = static_calibration(speed_model(), sweep_frame(order), rng=np.random.default_rng(3), n_particles=500,
                           settings=SETTINGS)
    key = ["max_v", "linearity"]
    pd.testing.assert_frame_equal(a.sort_values(key).reset_index(drop=True),
                                  b.sort_values(key).reset_index(drop=True))


@pytest.mark.parametrize("edit, message", [
    (lambda df: df.drop(columns="runs"), "missing column"),
    (lambda df: df.assign(max_v=df["max_v"].where(df.index != 3, 0.7)), "row 3 has max_v=0.7"),
    (lambda df: df.assign(success_pct=df["success_pct"].where(df.index != 2, np.nan)), "success_pct"),
    (lambda df: df.assign(runs=0), "runs must be a whole number"),
    (lambda df: df.assign(runs=df["runs"].where(df.index != 4, 2.5)), "row 4 has runs=2.5"),
    (lambda df: df.assign(success_pct=df["success_pct"].where(df.index != 1, 100.5)), "row 1 has runs=10.0, success_pct=100.5"),
    (lambda df: df.assign(success_pct=df["success_pct"].where(df.index != 5, -1.0)), "row 5 has"),
    (lambda df: df.iloc[:0], "no rows"),
])
def test_bad_sweeps_are_named(edit, message):
    with pytest.raises(DataError, match=message) as err:
        static_calibration(speed_model(), edit(sweep_frame()), rng=np.random.default_rng(0), n_particles=10,
                           settings=SETTINGS, source="docs/sweep.csv")
    assert "docs/sweep.csv" in str(err.value)


def frame(projected, measured, runs=None):
    n = len(projected)
    return pd.DataFrame({"projected_fail_pct": projected, "measured_fail_pct": measured,
                         "runs": [4] * n if runs is None else runs, "max_v": np.arange(n, dtype=float)})


def test_summary_rank_correlation_and_levels():
    f = frame([10, 20, 30, 40], [0, 25, 50, 100], runs=[4, 4, 4, 8])
    s = calibration_summary(f, named={"third": {"max_v": 2.0}, "absent": {"max_v": 9.0}})
    assert s["spearman"] == pytest.approx(1.0)
    assert s["mean_projected_pct"] == pytest.approx((10 + 20 + 30 + 80) / 5)
    assert s["mean_measured_pct"] == pytest.approx((0 + 25 + 50 + 200) / 5)
    assert s["third"] == {"projected_pct": 30.0, "measured_pct": 50.0, "runs": 4}
    assert s["absent"] is None
    assert calibration_summary(frame([1, 2, 3], [30, 20, 10]))["spearman"] == pytest.approx(-1.0)
    assert np.isnan(calibration_summary(frame([5, 5, 5], [0, 25, 50]))["spearman"])


def test_reliability_pools_runs_per_bin():
    f = frame([40, 10, 30, 20], [50, 0, 25, 25])  # 4 runs each
    rel = reliability(f, bins=2)
    assert rel["sets"].tolist() == [2, 2]
    assert rel["projected_pct"].tolist() == [15.0, 35.0]
    assert rel["measured_pct"].tolist() == [12.5, 37.5]  # 1 of 8, 3 of 8
    lo, hi = wilson_interval(3, 8)
    assert rel.loc[1, "measured_lo"] == pytest.approx(lo) and rel.loc[1, "measured_hi"] == pytest.approx(hi)


def test_decision_calibration_takes_the_first_decision_in_time():
    dec = pd.DataFrame({"behavior": ["efficient"] * 4 + ["friendly"] * 2,
                        "run_id": ["a", "a", "b", "b", "a", "a"],
                        "t": [1.0, 0.0, 0.0, 1.0, 0.0, 1.0],
                        "p_fail": [0.2, 0.6, 0.4, 0.0, 0.1, 0.3]})
    runs = pd.DataFrame({"behavior": ["efficient", "efficient", "friendly"], "run_id": ["a", "b", "a"],
                         "status": ["end", "estop", "end"]})
    out = decision_calibration(dec, runs).set_index("behavior")
    assert out.loc["efficient", "first_projected_fail_pct"] == pytest.approx(50.0)  # 0.6 and 0.4
    assert out.loc["efficient", "mean_projected_fail_pct"] == pytest.approx(30.0)  # 0.4 and 0.2
    assert out.loc["efficient", "measured_fail_pct"] == pytest.approx(50.0)
    assert out.loc["friendly", "measured_fail_pct"] == 0.0
    with pytest.raises(DataError, match="no row in runs"):
        decision_calibration(dec, runs.iloc[:2])
    with pytest.raises(DataError, match="missing column"):
        decision_calibration(dec.drop(columns="t"), runs)


def test_plot_has_both_panels():
    import matplotlib

    matplotlib.use("Agg")
    f = frame([10, 20, 30, 40, 50, 60], [0, 25, 25, 50, 75, 100])
    dec = pd.DataFrame({"behavior": ["efficient"], "first_projected_fail_pct": [60.0],
                        "measured_fail_pct": [7.0]})
    fig = plot_calibration(f, bins=3, named={"hand-tuned": {"max_v": 1.0}}, decisions=dec)
    assert len(fig.axes) == 2
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "hand-tuned" in labels


def test_objective_optimum_turns_safe_where_the_discount_says():
    from dbnlab.decision.calibration import measured_utility, objective_optimum
    from dbnlab.errors import ParameterError

    sweep = pd.DataFrame({"max_v": [0.3, 0.9, 1.2], "success_pct": [100.0, 50.0, 0.0],
                          "mean_time_s": [40.0, 20.0, np.nan]})
    # safe: 100 steps, always; risky: 50 steps, half the time -> safe iff g**50 > 0.5
    flip = 0.5 ** (1 / 50)
    u = measured_utility(sweep, 0.98, step_s=0.4)
    assert u[0] == pytest.approx(0.98 ** 100) and u[1] == pytest.approx(0.5 * 0.98 ** 50) and u[2] == 0.0
    opt = objective_optimum(sweep, [flip - 0.002, flip + 0.002], controls=("max_v",), step_s=0.4)
    assert opt["max_v"].tolist() == [0.9, 0.3]
    assert opt["success_pct"].tolist() == [50.0, 100.0]
    with pytest.raises(ParameterError, match="discount"):
        measured_utility(sweep, 1.5)
    with pytest.raises(DataError, match="no column"):
        objective_optimum(sweep, [0.97], controls=("max_v", "linearity"))


def test_preferred_set_breaks_exact_ties_by_fewest_changes():
    from dbnlab.decision.calibration import preferred_set

    f = pd.DataFrame({"max_v": [0.3, 0.9, 0.9, 0.9], "linearity": [2.5, 0.5, 2.5, 1.0],
                      "projected_utility": [0.05, 0.07, 0.07, 0.069]})
    assert preferred_set(f)["linearity"] == 0.5  # no set in force: the first of the ties
    assert preferred_set(f, start={"max_v": 0.55, "linearity": 2.5})["linearity"] == 2.5
    assert preferred_set(f, column="max_v")["linearity"] == 0.5
    with pytest.raises(DataError, match="no sets"):
        preferred_set(f.iloc[:0])


def test_confidence_and_hold_steps_of_the_projection():
    model = speed_model()
    # few counts behind the fast speed's transitions: no confidence in it
    model.confidence_counts_["mission_status"] = model.confidence_counts_["mission_status"] * np.array([1.0, 1.0, 0.001])[:, None, None]
    out = static_calibration(model, sweep_frame([4, 0, 2, 5, 1, 3]), rng=np.random.default_rng(1), n_particles=50,
                             settings=SETTINGS)
    conf = out.groupby("max_v")["confidence"].agg(["min", "max"])
    assert (conf["min"] == conf["max"]).all()
    assert conf.loc[0.9, "max"] < conf.loc[0.3, "min"] and conf.loc[0.9, "max"] < conf.loc[0.6, "min"]
    # the sets are held for the whole projection whatever the settings' hold_steps
    held = static_calibration(model, sweep_frame([4, 0, 2, 5, 1, 3]), rng=np.random.default_rng(1), n_particles=50,
                              settings={**SETTINGS, "hold_steps": 5, "start": {"max_v": 0.3, "linearity": 0.5}})
    pd.testing.assert_frame_equal(held, out)
    from dbnlab.errors import ParameterError

    with pytest.raises(ParameterError, match="n_particles"):
        static_calibration(model, sweep_frame(), rng=np.random.default_rng(1), n_particles=0, settings=SETTINGS)


def test_measured_utility_defaults_to_the_log_tick_and_accepts_no_discount():
    from dbnlab.decision.calibration import measured_utility, objective_optimum
    from dbnlab.rawlog import TICK_S

    sweep = pd.DataFrame({"max_v": [0.3, 0.9], "success_pct": [100.0, 80.0], "mean_time_s": [40.0, 20.0]})
    u = measured_utility(sweep, 0.99)
    assert u.tolist() == pytest.approx([0.99 ** (40.0 / TICK_S), 0.8 * 0.99 ** (20.0 / TICK_S)])
    assert measured_utility(sweep, 1.0).tolist() == pytest.approx([1.0, 0.8])
    # at one step a second the safe set wins (0.99 ** 40 > 0.8 * 0.99 ** 20); at the log's tick the fast one
    opt = objective_optimum(sweep, [0.99], controls=("max_v",), step_s=1.0)
    assert opt["max_v"].tolist() == [0.3]
    assert opt["utility"].tolist() == pytest.approx([0.99 ** 40])
    opt = objective_optimum(sweep, [0.99, 1.0], controls=("max_v",))
    assert opt["max_v"].tolist() == [0.9, 0.3]
    assert opt["mean_time_s"].tolist() == [20.0, 40.0]
    assert opt["utility"].tolist() == pytest.approx([0.8 * 0.99 ** (20.0 / TICK_S), 1.0])
    assert opt["discount"].tolist() == [0.99, 1.0]


def test_summary_rank_correlation_with_ties_is_spearmans_on_average_ranks():
    pr = np.array([10.0, 10.0, 30.0, 20.0, 20.0, 50.0])
    me = np.array([0.0, 25.0, 50.0, 25.0, 75.0, 75.0])

    def avg_ranks(x):
        return np.array([np.sum(x < v) + (np.sum(x == v) + 1) / 2 for v in x])

    ra, rb = avg_ranks(pr), avg_ranks(me)
    expected = np.sum((ra - ra.mean()) * (rb - rb.mean())) / np.sqrt(np.sum((ra - ra.mean()) ** 2) * np.sum((rb - rb.mean()) ** 2))
    assert calibration_summary(frame(pr, me))["spearman"] == pytest.approx(expected)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isnan(calibration_summary(frame([5, 6, 7], [20, 20, 20]))["spearman"])
    assert np.isnan(calibration_summary(frame([5], [20]))["spearman"])
    assert calibration_summary(frame([1, 2], [30, 10]))["spearman"] == pytest.approx(-1.0)


def test_summary_of_a_named_set_is_its_first_row():
    f = frame([10, 20, 30], [0, 25, 50], runs=[4, 6, 8]).assign(linearity=[0.5, 2.5, 2.5])
    s = calibration_summary(f, named={"smooth": {"linearity": 2.5}})
    assert s["smooth"] == {"projected_pct": 20.0, "measured_pct": 25.0, "runs": 6}


def test_reliability_weights_by_runs_and_rounds_failed_runs():
    # 3 runs at 33.33 % failure (a rate written with four digits): 1 failed run
    f = frame([10, 30, 20, 40], [33.33, 0, 50, 100], runs=[3, 2, 6, 1])
    rel = reliability(f, bins=2)
    assert rel["runs"].tolist() == [9, 3]
    assert rel["projected_pct"].tolist() == pytest.approx([(10 * 3 + 20 * 6) / 9, (30 * 2 + 40 * 1) / 3])
    assert rel["measured_pct"].tolist() == pytest.approx([100 * 4 / 9, 100 * 1 / 3])
    lo, hi = wilson_interval(4, 9)
    assert (rel.loc[0, "measured_lo"], rel.loc[0, "measured_hi"]) == pytest.approx((lo, hi))
    # more bins than sets: one set a bin
    many = reliability(f, bins=6)
    assert many["sets"].tolist() == [1, 1, 1, 1]
    assert many["projected_pct"].tolist() == [10.0, 20.0, 30.0, 40.0]
