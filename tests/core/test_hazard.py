"""The failure-hazard correction fitted on held-parameter runs (dbnlab.learning.hazard)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from dbnlab.errors import DataError, ModelError, ParameterError
from dbnlab.learning.hazard import (
    HazardCorrection,
    apply_hazard_correction,
    controllable_parents,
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


def _oracle_steps(model: DBN, data: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Plain loop over each run: the steps from an under-way status (begin/normal) to normal or
    fail, as (offset, failed, speed, margin); the offset read off the true table (every status
    parent is observed, so the one-step forecast is the table row)."""
    table = model.transition["mission_status"]
    offset, failed, speed, margin = [], [], [], []
    for _, run in data.groupby("run", sort=False):
        rows = run.to_dict("records")
        for before, row in zip(rows, rows[1:]):
            if before["mission_status"] not in ("begin", "normal") or row["mission_status"] not in ("normal", "fail"):
                continue
            s, m = int(row["speed"][1]), ("near", "far").index(row["margin"])
            p = table[STATUS.index(before["mission_status"]), s, m]
            offset.append(np.log(p[3] / p[1]))
            failed.append(row["mission_status"] == "fail")
            speed.append(s)
            margin.append(m)
    return np.array(offset), np.array(failed), np.array(speed), np.array(margin)


def _hand_runs() -> pd.DataFrame:
    """Runs that start mid-mission after a run cut while under way, that keep logging ``fail``
    after failing, and that end: each steps' status as one letter (b n e f)."""
    runs = {"r0": ("bnnf", 0, 0), "r1": ("bnn", 1, 1), "r2": ("nnf", 2, 0), "r3": ("nfff", 2, 1),
            "r4": ("bnne", 1, 0), "r5": ("bf", 0, 1)}
    code = dict(zip("bnef", STATUS))
    rows = [{"run": r, "speed": f"s{s}", "margin": ("near", "far")[m], "mission_status": code[c], "x": "a"}
            for r, (seq, s, m) in runs.items() for c in seq]
    return pd.DataFrame(rows)


def test_the_fitted_steps_are_the_under_way_steps_of_each_run():
    model = _model(FLAT)
    model.initial["mission_status"] = np.broadcast_to([0.5, 0.5, 0.0, 0.0], (3, 2, 4)).copy()  # may start mid-mission
    for data in (_hand_runs(), _held_runs(_model(TRUE), 200, 60, np.random.default_rng(5))):
        corr = fit_hazard_correction(model, data, penalty=1.0)
        _, failed, _, _ = _oracle_steps(model, data)
        assert (corr.n_rows, corr.n_failures, corr.n_runs) == (failed.size, int(failed.sum()), data["run"].nunique())


def test_the_correction_is_the_optimum_of_the_penalised_likelihood():
    model = _model(FLAT)
    data = _held_runs(_model(TRUE), 300, 60, np.random.default_rng(6))
    penalty = 2.0
    corr = fit_hazard_correction(model, data, penalty=penalty)
    offset, failed, speed, margin = _oracle_steps(model, data)
    by_block = dict(zip(corr.blocks, corr.terms))
    z = offset + by_block[("speed",)][speed] + by_block[("margin",)][margin] + by_block[("speed", "margin")][2 * speed + margin]
    y = failed.astype(float)
    np.testing.assert_allclose(corr.nll_before, np.sum(np.logaddexp(0.0, offset) - y * offset), rtol=1e-9)
    np.testing.assert_allclose(corr.nll_after, np.sum(np.logaddexp(0.0, z) - y * z), rtol=1e-9)
    # stationary point of nll + penalty / 2 * |beta|^2: per term, residuals + penalty * term = 0
    resid = 1.0 / (1.0 + np.exp(-z)) - y
    for block, idx in ((("speed",), speed), (("margin",), margin), (("speed", "margin"), 2 * speed + margin)):
        grad = np.bincount(idx, weights=resid, minlength=by_block[block].size) + penalty * by_block[block]
        np.testing.assert_allclose(grad, 0.0, atol=2e-3)
    # and the corrected table gives the fitted probabilities (every status parent observed)
    fixed = apply_hazard_correction(model, corr).transition["mission_status"]
    prev = np.array([0 if np.isclose(o, offset[0]) else 1 for o in offset])  # begin and normal rows share their law here
    q = fixed[prev, speed, margin, 3] / (fixed[prev, speed, margin, 3] + fixed[prev, speed, margin, 1])
    np.testing.assert_allclose(q, 1.0 / (1.0 + np.exp(-z)), rtol=1e-9)


def test_a_missing_control_value_on_a_fitted_step_is_refused():
    data = _hand_runs()
    data = data[data["run"].isin(["r0", "r1", "r4", "r5"])].reset_index(drop=True)  # runs from begin
    data.loc[2, "speed"] = None  # r0's second normal step
    with pytest.raises(DataError, match="miss values of the control 'speed'"):
        fit_hazard_correction(_model(FLAT), data)


def test_the_correction_json_round_trip_keeps_every_field():
    corr = fit_hazard_correction(_model(FLAT), _held_runs(_model(TRUE), 100, 60, np.random.default_rng(7)))
    back = HazardCorrection.from_json(json.loads(json.dumps(corr.to_json())))
    for field in dataclasses.fields(HazardCorrection):
        a, b = getattr(back, field.name), getattr(corr, field.name)
        if field.name == "terms":
            assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
        else:
            assert a == b, field.name


def test_only_root_same_slice_parents_are_controllable():
    model = _model(FLAT)
    parents = {**model.parents, "mission_status": [*model.parents["mission_status"], ("x", 0)]}
    table = np.repeat(model.transition["mission_status"][..., None, :], 2, axis=-2)
    init = np.repeat(model.initial["mission_status"][..., None, :], 2, axis=-2)
    with_x = DBN(list(model.variables), parents, transition={**model.transition, "mission_status": table},
                 initial={**model.initial, "mission_status": init})
    assert controllable_parents(with_x) == ("speed", "margin")
