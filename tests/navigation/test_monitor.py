"""The mission monitor and the operator replayed from the raw log: every row carries the state
the control step and the operator saw (pose, speed, scan, people), so the end conditions, the
operator's judgement and the robot's dynamics can be recomputed from it by their definitions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dbnlab import rawlog
from dbnlab.navigation import StaticSchedule, parse_map, simulate_run
from dbnlab.navigation.nd import path_clearance
from dbnlab.navigation.operator import MONITOR, OPERATOR, judge
from dbnlab.navigation.params import HAND_TUNED, ROBOT_RADIUS_M
from dbnlab.navigation.sim import A_V, A_W, LASER, ODOM_SCALE_STD, ODOM_V_STD, ODOM_W_STD

FAST = dict(HAND_TUNED, max_v=1.2, security_distance=0.05)
TICK = rawlog.TICK_S


def _walker(speed):
    return [{"waypoints": [[6.5, 1.5], [0.5, 1.5]], "speed": speed, "radius": 0.25, "loop": False, "attentive": False}]


def _conditions(log, goal, time_limit):
    """Per row, which end conditions hold (by the monitor's definitions)."""
    n = len(log)
    t = log["t"].to_numpy()
    x, y, v = log["truth_x"].to_numpy(), log["truth_y"].to_numpy(), log["truth_v"].to_numpy()
    scans = rawlog.scan_array(log).astype(float)
    ang = LASER.angles
    body = ROBOT_RADIUS_M + MONITOR.estop_lateral_margin_m
    out = {k: np.zeros(n, bool) for k in ("estop", "fail_button", "end", "timeout", "time_limit")}
    rem = log["path_remaining_m"].to_numpy()
    for i in range(n):
        rr = scans[i]
        fwd, lat = rr * np.cos(ang), rr * np.sin(ang)
        hit = (fwd > 0) & (np.abs(lat) < body) & (rr < LASER.range_max - 1e-3)
        if v[i] > MONITOR.estop_min_v and hit.any():
            clear = (fwd[hit] - np.sqrt(body**2 - lat[hit] ** 2)).min()
            out["estop"][i] = clear < v[i] ** 2 / (2 * A_V) + MONITOR.estop_range_m
        ttc = log["truth_ttc_s"].iloc[i]
        out["fail_button"][i] = bool(ttc < OPERATOR.fail_ttc_s and log["truth_nearest_person_m"].iloc[i] < OPERATOR.fail_range_m)
        out["end"][i] = math.hypot(x[i] - goal[0], y[i] - goal[1]) < MONITOR.goal_tolerance_m
        j = i - round(MONITOR.still_window_s / TICK)
        still = j >= 0 and math.hypot(x[i] - x[j], y[i] - y[j]) < MONITOR.still_min_m
        jp = i - round(MONITOR.progress_window_s / TICK)
        stalled = jp >= 0 and rem[jp] - rem[i] < MONITOR.progress_min_m
        out["timeout"][i] = still or stalled
        out["time_limit"][i] = t[i] >= time_limit - 1e-9
    return out


def _check_ends_by_definition(log, summary, doc, time_limit):
    cond = _conditions(log, doc["goal"], time_limit)
    for cause, held in cond.items():
        early = np.flatnonzero(held[:-1])
        assert len(early) == 0, f"{cause} held at t={log['t'].iloc[early[0]]:.1f} s but the run went on"
    cause = "end" if summary["status"] == "end" else summary["fail_cause"]
    last_t = float(log["t"].iloc[-1])
    if cause == "end" or math.isclose(summary["event_time_s"], last_t, abs_tol=1e-6):
        assert cond[cause][-1], f"the run ended by {cause} at t={last_t} s without its condition"
    else:  # a control step between two log ticks ended it; the next tick logs it
        assert last_t - TICK < summary["event_time_s"] < last_t
    assert (log["status"].iloc[-1], log["event"].iloc[-1].split(";")[-1]) == (
        ("end", "goal") if cause == "end" else ("fail", cause)
    )


def _scenario(name, corridor_doc):
    """(map document, parameters, max_time_s) of a named scene."""
    if name == "goal":
        return corridor_doc(), HAND_TUNED, None
    if name.startswith("time_limit"):
        return corridor_doc(), HAND_TUNED, float(name.split("-")[1])
    if name.startswith("walker"):  # fail button at hand-tuned speed, e-stops when fast
        _, speed, fast = name.split("-")
        return corridor_doc(obstacles=[], people=_walker(float(speed))), FAST if fast == "fast" else HAND_TUNED, None
    if name.startswith("bystander"):  # standing beside the path: passed within the intimate zone
        person = {"waypoints": [[3.5, 2.1]], "speed": 0.5, "radius": 0.25, "loop": False, "attentive": False}
        return corridor_doc(obstacles=[], people=[person]), FAST if name.endswith("fast") else HAND_TUNED, None
    walls = corridor_doc()["walls"] + [[4, 0, 4, 1.05], [4, 1.95, 4, 3]]  # a 0.9 m door
    return corridor_doc(walls=walls, obstacles=[]), dict(HAND_TUNED, size_growing=0.25), None  # blocked


SCENES = [("goal", 0), ("goal", 1), ("time_limit-6.0", 0), ("time_limit-6.2", 0), ("blocked", 0), ("bystander-hand", 0), ("bystander-fast", 0)] + [
    (f"walker-{speed}-{fast}", seed) for speed in ("0.5", "1.0") for fast in ("hand", "fast") for seed in range(3)
]
_RUNS: dict = {}


@pytest.fixture(name="simulated")
def simulated_fixture(corridor_doc):
    """Runs of the named scenes, each simulated once per module."""

    def run(name, seed):
        doc, params, max_t = _scenario(name, corridor_doc)
        if (name, seed) not in _RUNS:
            rng = np.random.default_rng(seed)
            _RUNS[name, seed] = simulate_run(parse_map(doc), StaticSchedule(params), rng=rng, max_time_s=max_t)
        return (doc, params, max_t, *_RUNS[name, seed])

    return run


@pytest.mark.parametrize(("scene", "seed"), SCENES)
def test_runs_end_at_the_first_tick_an_end_condition_holds(simulated, scene, seed):
    doc, params, max_t, log, summary = simulated(scene, seed)
    limit = doc["time_limit_s"] if max_t is None else min(doc["time_limit_s"], max_t)
    _check_ends_by_definition(log, summary, doc, limit)


def test_the_causes_replayed_are_all_exercised(simulated):
    causes = {simulated(*scene)[-1]["fail_cause"] or "end" for scene in SCENES}
    assert causes == {"end", "time_limit", "fail_button", "estop", "timeout"}


def test_time_limit_ends_at_the_first_log_tick_at_or_after_it(simulated):
    for max_t, last in ((6.0, 6.0), (6.2, 6.4)):
        *_, log, summary = simulated(f"time_limit-{max_t}", 0)
        assert summary["fail_cause"] == "time_limit" and log["t"].iloc[-1] == pytest.approx(last)
        np.testing.assert_allclose(log["t"], TICK * np.arange(len(log)), atol=1e-9)


@pytest.mark.parametrize(("scene", "seed"), SCENES)
def test_speeds_respect_the_limits_and_the_odometry_follows_them(simulated, scene, seed):
    doc, params, max_t, log, _ = simulated(scene, seed)
    v, w = log["truth_v"].to_numpy(), log["truth_w"].to_numpy()
    assert (v <= params["max_v"] + 1e-9).all() and (v >= -1e-9).all()
    assert (np.abs(w) <= params["max_w"] + 1e-9).all()
    dv, dw = np.diff(v[:-1]), np.diff(w[:-1])  # the last row may follow the stop at the end
    assert (np.abs(dv) <= A_V * TICK + 1e-9).all() and (np.abs(dw) <= A_W * TICK + 1e-9).all()
    # odometry: measured speed = true speed with 3 % scale and additive noise (within 5 sigma)
    assert (np.abs(log["v"] - v) <= 5 * (ODOM_SCALE_STD * np.abs(v) + ODOM_V_STD)).all()
    assert (np.abs(log["w"] - w) <= 5 * (ODOM_SCALE_STD * np.abs(w) + ODOM_W_STD)).all()


@pytest.mark.parametrize(("scene", "seed"), SCENES)
def test_operator_judgement_replays_from_the_logged_truth(simulated, scene, seed):
    doc, params, max_t, log, _ = simulated(scene, seed)
    radius = [p["radius"] for p in doc["people"]]
    ang = LASER.angles
    scans = rawlog.scan_array(log).astype(float)
    prev_v, stopped = 0.0, 0.0
    for i, row in enumerate(log.itertuples(index=False)):
        v = row.truth_v
        if radius:
            rel = np.array([row.truth_person_00_x - row.truth_x, row.truth_person_00_y - row.truth_y])
            person = math.hypot(*rel) - radius[0] - ROBOT_RADIUS_M
            assert row.truth_nearest_person_m == pytest.approx(person, abs=1e-9)
            v_tow = v * (rel[0] * math.cos(row.truth_theta) + rel[1] * math.sin(row.truth_theta)) / math.hypot(*rel)
            assert row.truth_nearest_obstacle_m <= person + 1e-12  # people are obstacles too
        else:
            person, v_tow = np.inf, 0.0
        ttc = np.inf if np.isnan(row.truth_ttc_s) else row.truth_ttc_s
        accel = (v - prev_v) / TICK
        stopped = stopped + TICK if v < OPERATOR.stopped_v else 0.0
        front = min(path_clearance(scans[i], ang, 0.0), LASER.range_max)
        now = judge(v=v, accel=accel, person_dist=person, v_towards_person=v_tow, ttc=ttc, front_clear=front,
                    obstacle_dist=row.truth_nearest_obstacle_m, stopped_s=stopped, a_max=A_V)
        assert row.truth_adequacy_now == now, f"row {i} (t={row.t:.1f} s)"
        prev_v = v


@pytest.mark.parametrize(("scene", "seed"), SCENES)
def test_status_begins_before_two_seconds_and_person_close_marks_each_entry(simulated, scene, seed):
    doc, params, max_t, log, _ = simulated(scene, seed)
    body = log.iloc[:-1]
    np.testing.assert_array_equal(body["status"] == "begin", body["t"] < rawlog.BEGIN_S - 1e-9)
    assert set(body["status"]) <= {"begin", "normal"}
    if doc["people"]:
        inside = (log["truth_nearest_person_m"] < OPERATOR.intimate_m).to_numpy()
        entered = inside & ~np.concatenate([[False], inside[:-1]])
        np.testing.assert_array_equal(log["event"].str.contains("person_close").to_numpy(), entered)
