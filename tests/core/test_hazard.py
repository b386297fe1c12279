"""The failure-hazard correction fitted on held-parameter runs (dbnlab.learning.hazard)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dbnlab.errors import DataError, ModelError, ParameterError
from dbnlab.learning.hazard import (
    HazardCorrection,
    apply_hazard_correction,
    correction_table,
    fit_hazard_correction,
)
from dbnlab.model.dbn import DBN, Variable

STATUS = ("begin", "normal", "end", "fail")


def _model(p_fail: dict[tuple[int, int], float], p_end: float = 0.02) -> DBN:
    """Two controls (speed: 3 states, margin: 2) and the mission status, whose failure
    probability per step is ``p_fail[(speed, margin)]``; a noise variable ``x`` alongside."""
    speed = Variable("speed", ("s0", "s1", "s2"))
    margin = Variable("margin", ("near", "far"))
    status = Variable("mission_status", STATUS)
    x = Variable("x", ("a", "b"))
    parents = {"mission_status": [("mission_status", 1), ("speed", 0), ("margin", 0)], "x": [("x", 1)]}
    st = np.zeros((4, 3, 2, 4))
    for prev in range(4):
        for s in range(3):
            for m in range(2):
                if prev >= 2:
                    st[prev, s, m] = np.eye(4)[prev]
                else:
                    f = p_fail[(s, m)]
                    st[prev, s, m] = [0.0, 1 - p_end - f, p_end, f]
    init = np.broadcast_to([1.0, 0.0, 0.0, 0.0], (3, 2, 4))
    return DBN([speed, margin, status, x], parents,
               transition={"mission_status": st, "x": np.array([[0.8, 0.2], [0.3, 0.7]])},
               initial={"mission_status": init})


def _held_runs(truth: DBN, n_runs: int, length: int, rng: np.random.Generator) -> pd.DataFrame:
    """Runs that each hold one (speed, margin) drawn uniformly, simulated from ``truth``."""
    rows = []
    table = truth.transition["mission_status"]
    for r in range(n_runs):
        s, m = int(rng.integers(3)), int(rng.integers(2))
        status = 0
        for _ in range(length):
            rows.append({"run": f"r{r}", "speed": f"s{s}", "margin": ("near", "far")[m],
                         "mission_status": STATUS[status], "x": "ab"[int(rng.integers(2))]})
            if status >= 2:
                break
            status = int(rng.choice(4, p=table[status, s, m]))
    return pd.DataFrame(rows)


TRUE = {(0, 0): 0.004, (0, 1): 0.002, (1, 0): 0.02, (1, 1): 0.005, (2, 0): 0.08, (2, 1): 0.01}
FLAT = {k: 0.015 for k in TRUE}  # a hazard learned where the effects were blended


def test_the_correction_recovers_the_held_effects():
    rng = np.random.default_rng(0)
    data = _held_runs(_model(TRUE), 1500, 120, rng)
    wrong = _model(FLAT)
    corr = fit_hazard_correction(wrong, data, penalty=0.1)
    assert corr.n_failures > 200 and corr.nll_after < corr.nll_before
    fixed = apply_hazard_correction(wrong, corr)
    got = fixed.transition["mission_status"][1, :, :, 3]
    want = np.array([[TRUE[(s, m)] for m in range(2)] for s in range(3)])
    # within 25 % of the truth everywhere (the wrong model was off by up to 7x)
    np.testing.assert_allclose(got, want, rtol=0.25)
    # the corrected model forecasts the failures that happen at every speed, the wrong one does not
    from dbnlab.experiments.learning import failure_scores

    check = _held_runs(_model(TRUE), 600, 120, np.random.default_rng(1))
    for _, part in check.groupby("speed"):
        ll_wrong, forecast_wrong, failures = failure_scores(wrong, part)
        ll_fixed, forecast_fixed, _ = failure_scores(fixed, part)
        assert ll_fixed > ll_wrong
        assert abs(forecast_fixed - failures) < 0.3 * failures
        assert abs(forecast_fixed - failures) < abs(forecast_wrong - failures)
    table = correction_table(corr, wrong)
    assert set(table["control"]) == {"speed", "margin"} and len(table) == 5


def test_applying_the_correction_keeps_everything_else():
    model = _model(FLAT)
    zero = HazardCorrection((("speed",), ("margin",), ("speed", "margin")),
                            (np.zeros(3), np.zeros(2), np.zeros(6)), 1.0, 1, 1, 0, 0.0, 0.0)
    np.testing.assert_allclose(apply_hazard_correction(model, zero).transition["mission_status"],
                               model.transition["mission_status"], rtol=1e-12, atol=1e-15)
    some = HazardCorrection((("speed",),), (np.array([-1.0, 0.0, 2.0]),), 1.0, 1, 1, 0, 0.0, 0.0)
    out = apply_hazard_correction(model, some)
    t0, t1 = model.transition["mission_status"], out.transition["mission_status"]
    np.testing.assert_allclose(t1.sum(axis=-1), 1.0)
    # terminal rows, the begin and end probabilities and the other CPDs are untouched
    np.testing.assert_array_equal(t1[2:], t0[2:])
    np.testing.assert_array_equal(t1[..., [0, 2]], t0[..., [0, 2]])
    np.testing.assert_array_equal(out.transition["x"], model.transition["x"])
    # the log-odds of failing rather than going on moved by the terms
    lo = lambda t: np.log(t[1, :, :, 3] / t[1, :, :, 1])  # noqa: E731
    np.testing.assert_allclose(lo(t1) - lo(t0), np.array([-1.0, 0.0, 2.0])[:, None] * np.ones((3, 2)))
    assert model.metadata.get("hazard_correction") is None
    assert HazardCorrection.from_json(out.metadata["hazard_correction"]).blocks == (("speed",),)


def test_the_correction_survives_a_save_and_load(tmp_path):
    data = _held_runs(_model(TRUE), 200, 60, np.random.default_rng(3))
    model = _model(FLAT)
    corr = fit_hazard_correction(model, data)
    fixed = apply_hazard_correction(model, corr)
    fixed.save(tmp_path / "m.dbn")
    back = DBN.load(tmp_path / "m.dbn")
    np.testing.assert_array_equal(back.transition["mission_status"], fixed.transition["mission_status"])
    again = HazardCorrection.from_json(back.metadata["hazard_correction"])
    assert again.blocks == corr.blocks and again.n_rows == corr.n_rows
    for a, b in zip(again.terms, corr.terms):
        np.testing.assert_array_equal(a, b)


def test_bad_input_is_refused():
    model = _model(FLAT)
    data = _held_runs(_model(TRUE), 20, 30, np.random.default_rng(4))
    with pytest.raises(ParameterError, match="penalty"):
        fit_hazard_correction(model, data, penalty=0.0)
    with pytest.raises(DataError, match="no rows"):
        fit_hazard_correction(model, data.iloc[:0])
    with pytest.raises(DataError, match="'run' column"):
        fit_hazard_correction(model, data.drop(columns="run"))
    bare = DBN([Variable("x", ("a", "b"))], {"x": [("x", 1)]})
    with pytest.raises(ModelError, match="no 'mission_status'"):
        fit_hazard_correction(bare, data)
    no_control = DBN([Variable("mission_status", STATUS)], {"mission_status": [("mission_status", 1)]})
    with pytest.raises(ModelError, match="no controllable parent"):
        fit_hazard_correction(no_control, data[["run", "mission_status"]])
    other = HazardCorrection((("power",),), (np.zeros(2),), 1.0, 1, 1, 0, 0.0, 0.0)
    with pytest.raises(ModelError, match="power"):
        apply_hazard_correction(model, other)
