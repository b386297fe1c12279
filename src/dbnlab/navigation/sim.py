"""One navigation run, and many in parallel.

Time base: physics (people, robot dynamics, odometry, collisions) every :data:`DT_S` = 0.1 s;
ND control (scan, local goal, ND, e-stop, fail button) every 0.2 s (5 Hz); a raw-log row every
0.4 s (2.5 Hz); the schedule every 1 s. At a log tick the order is: schedule (when due), scan,
ND, monitor, operator, row, then physics. The run ends at the first of: goal reached
(``end``), collision, e-stop, fail button, timeout or time limit (``fail``); the last row, at the
next log tick, carries the final status and the cause as its event. The time limit is kept to
the physics step: a goal reached after it does not count, and ``event_time_s`` is the limit
itself when it falls between two log ticks (``duration_s``, the last row's time, is then the
tick after it).

The robot is a B21R-like disc of radius 0.27 m with differential drive: speeds follow the
references within acceleration limits :data:`A_V` and :data:`A_W`; odometry integrates the
measured speeds (scale and additive noise) and drifts. The global path is the planner grid of
:class:`dbnlab.navigation.world.Planner`; ND's local goal is the farthest point of that path
within :data:`LOCAL_GOAL_M` that is in line of sight (localisation is assumed good: the planner
uses the true pose).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dbnlab import rawlog
from dbnlab.errors import ParameterError
from dbnlab.navigation.laser import LaserSpec, scan
from dbnlab.navigation.nd import NDState, nd_step, path_clearance, wrap
from dbnlab.navigation.operator import MONITOR, OPERATOR, OperatorModel, judge, time_to_collision
from dbnlab.navigation.params import PARAMETER_NAMES, ROBOT_RADIUS_M, snap
from dbnlab.navigation.people import Crowd
from dbnlab.navigation.schedules import CALL_PERIOD_S, Schedule, ScheduleFactory
from dbnlab.navigation.schedules import schedule_factory as _named_factory
from dbnlab.navigation.world import World, load_map, point_segment_distance

DT_S = 0.1
CONTROL_EVERY = 2
LOG_EVERY = 4
SCHEDULE_EVERY = round(CALL_PERIOD_S / DT_S)
A_V = 0.6
"""Linear acceleration limit (m/s^2)."""
A_W = 2.0
"""Angular acceleration limit (rad/s^2)."""
ODOM_SCALE_STD = 0.03
ODOM_V_STD = 0.01
ODOM_W_STD = 0.02
LOCAL_GOAL_M = 2.0
MEMORY_STEPS = 15
"""Control steps (3 s) of returns kept in the local map that fills ND's unseen sectors."""
MEMORY_RANGE_M = 4.0
LASER = LaserSpec()

assert math.isclose(LOG_EVERY * DT_S, rawlog.TICK_S)

_TRUTH_FLOAT = ("truth_x", "truth_y", "truth_theta", "truth_v", "truth_w", "truth_nearest_person_m",
                "truth_nearest_obstacle_m", "truth_ttc_s")


def _as_world(world_or_map: World | str | os.PathLike) -> World:
    return world_or_map if isinstance(world_or_map, World) else load_map(world_or_map)


class _Log:
    """Preallocated columns of one run's raw log."""

    def __init__(self, n_max: int, n_people: int, run_id: str):
        self.n = 0
        self.run_id = run_id
        self.f = {c: np.zeros(n_max) for c, (k, _, _) in rawlog.COLUMNS.items() if k == "float"}
        self.f.update({c: np.zeros(n_max) for c in _TRUTH_FLOAT})
        self.pp = np.zeros((n_max, n_people, 2))
        self.valleys = np.zeros(n_max, dtype=np.int64)
        self.people_near = np.zeros(n_max, dtype=np.int64)
        self.s: dict[str, list[str]] = {c: [] for c in ("nd_situation", "status", "adequacy", "event", "truth_zone", "truth_adequacy_now")}
        self.scan = np.zeros((n_max, LASER.n_beams), dtype=np.float32)

    def frame(self, last: int | None = None) -> pd.DataFrame:
        n = self.n
        lo = 0 if last is None else max(0, n - last)
        cols: dict[str, Any] = {"run_id": pd.array([self.run_id] * (n - lo), dtype="str")}
        for c, (kind, _, _) in rawlog.COLUMNS.items():
            if c == "run_id":
                continue
            if kind == "float":
                cols[c] = self.f[c][lo:n]
            elif kind == "int":
                cols[c] = self.valleys[lo:n]
            else:
                cols[c] = pd.array(self.s[c][lo:n], dtype="str")
        for c in _TRUTH_FLOAT:
            cols[c] = self.f[c][lo:n]
        cols["truth_zone"] = pd.array(self.s["truth_zone"][lo:n], dtype="str")
        cols["truth_people_near"] = self.people_near[lo:n]
        cols["truth_adequacy_now"] = pd.array(self.s["truth_adequacy_now"][lo:n], dtype="str")
        for i in range(self.pp.shape[1]):
            cols[f"truth_person_{i:02d}_x"] = self.pp[lo:n, i, 0]
            cols[f"truth_person_{i:02d}_y"] = self.pp[lo:n, i, 1]
        base = pd.DataFrame(cols)
        scan_df = pd.DataFrame(self.scan[lo:n], columns=rawlog.scan_column_names(LASER.n_beams))
        nc = len(rawlog.COLUMNS)
        out = pd.concat([base.iloc[:, :nc], scan_df, base.iloc[:, nc:]], axis=1)
        return out


def simulate_run(
    world_or_map: World | str | os.PathLike,
    schedule: Schedule,
    *,
    rng: np.random.Generator,
    record_path: str | os.PathLike | None = None,
    run_id: str | None = None,
    max_time_s: float | None = None,
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Simulate one navigation.

    Returns the raw log (schema of :mod:`dbnlab.rawlog`, one row per 0.4 s, ``truth_*``
    columns included, also ``truth_person_NN_x/y`` for each person of the map) and a summary
    dict (the ``runs.csv`` fields without map/run/seed/schedule). ``record_path`` also writes a
    rerun recording (:func:`dbnlab.navigation.record.record_run`). ``max_time_s`` caps the run
    below the map's time limit.
    """
    world = _as_world(world_or_map)
    planner = world.planner
    assert planner is not None
    run_id = run_id or world.name
    r_laser, r_people, r_robot, r_op = rng.spawn(4)
    time_limit = world.time_limit_s if max_time_s is None else min(world.time_limit_s, max_time_s)
    n_steps = int(round(time_limit / DT_S))
    n_max = n_steps // LOG_EVERY + 2
    crowd = Crowd.from_world(world, rng=r_people)
    P = len(crowd)
    log = _Log(n_max, P, run_id)
    op = OperatorModel(rawlog.TICK_S, rng=r_op)
    nd_state = NDState()
    static_segs = world.segments
    static_circ = world.circles
    angles = LASER.angles
    log_rows = getattr(schedule, "log_rows", None)
    empty_view: pd.DataFrame | None = None
    memory: list[np.ndarray] = []  # odometry-frame points of earlier scans
    cos_a, sin_a = np.cos(angles), np.sin(angles)

    pose = world.start.astype(float).copy()  # true x, y, theta
    odom = pose.copy()
    v = w = 0.0
    v_ref = w_ref = 0.0
    v_meas = w_meas = 0.0
    params: dict[str, float] | None = None
    situation, n_valleys = "STOP", 0
    last_scan = np.full(LASER.n_beams, LASER.range_max, dtype=np.float32)
    ended: str | None = None  # "end" or a fail cause
    ended_at = 0.0
    path_len = 0.0
    n_changes = 0
    min_person = np.inf
    pos_hist: list[tuple[float, float, float]] = []  # (t, x, y) at log ticks
    prog_hist: list[tuple[float, float]] = []  # (t, path remaining)
    stopped_s = 0.0
    prev_v_tick = 0.0
    changed = False
    personal_events = False

    for k in range(n_steps + LOG_EVERY + 1):
        t = k * DT_S
        log_tick = k % LOG_EVERY == 0
        if ended is None and k % SCHEDULE_EVERY == 0:
            if log_rows == 0:
                if empty_view is None:
                    empty_view = log.frame(last=0)
                view = empty_view
            else:
                view = log.frame(last=log_rows)
            new = snap(schedule(view, t), where=f"schedule at t={t:.1f} s")
            if params is not None and new != params:
                n_changes += 1
                changed = True
            params = new
        assert params is not None
        # ------------------------------------------------------------ control step
        if k % CONTROL_EVERY == 0 and ended is None:
            if P:
                circles = np.concatenate([static_circ, np.column_stack([crowd.pos, crowd.radius])])
            else:
                circles = static_circ
            last_scan = scan(pose, LASER, static_segs, circles, rng=r_laser)
            # local goal: farthest path point within LOCAL_GOAL_M in line of sight
            path = planner.path_from(pose[:2], LOCAL_GOAL_M * 1.5)
            dd = np.hypot(path[:, 0] - pose[0], path[:, 1] - pose[1])
            cand = np.flatnonzero(dd <= LOCAL_GOAL_M)
            if len(cand) and np.hypot(*(world.goal - pose[:2])) <= LOCAL_GOAL_M and planner.line_free(pose[:2], world.goal[None])[0]:
                lg = world.goal
            elif len(cand):
                vis = planner.line_free(pose[:2], path[cand])
                lg = path[cand[np.flatnonzero(vis)[-1]]] if vis.any() else path[cand[0]]
            else:
                lg = path[min(1, len(path) - 1)]
            c, s = math.cos(pose[2]), math.sin(pose[2])
            gx, gy = lg[0] - pose[0], lg[1] - pose[1]
            goal_r = np.array([c * gx + s * gy, -s * gx + c * gy])
            # local map: earlier returns (odometry frame) into the robot frame
            oc, os_ = math.cos(odom[2]), math.sin(odom[2])
            if memory:
                m = np.concatenate(memory)
                mx, my = m[:, 0] - odom[0], m[:, 1] - odom[1]
                mem_r = np.column_stack([oc * mx + os_ * my, -os_ * mx + oc * my])
            else:
                mem_r = None
            rr = last_scan.astype(float)
            near_m = rr < MEMORY_RANGE_M
            px, py = rr[near_m] * cos_a[near_m], rr[near_m] * sin_a[near_m]
            memory.append(np.column_stack([odom[0] + oc * px - os_ * py, odom[1] + os_ * px + oc * py]))
            if len(memory) > MEMORY_STEPS:
                memory.pop(0)
            out = nd_step(rr, angles, LASER.range_max, goal_r, params, nd_state, pose[2], mem_r)
            v_ref, w_ref, situation, n_valleys = out.v, out.w, out.situation, out.n_valleys
            # e-stop: a return too close in the front cone while moving
            # e-stop: a return in the path of the body closer than the braking distance
            if v > MONITOR.estop_min_v:
                fwd, lat = rr * cos_a, rr * sin_a
                body = ROBOT_RADIUS_M + MONITOR.estop_lateral_margin_m
                hit = (fwd > 0) & (np.abs(lat) < body) & (rr < LASER.range_max - 1e-3)
                if hit.any():
                    clear = float((fwd[hit] - np.sqrt(body * body - lat[hit] ** 2)).min())
                    if clear < v * v / (2 * A_V) + MONITOR.estop_range_m:
                        ended, ended_at = "estop", t
            # fail button: time to collision with a person
            if ended is None and P:
                rel = crowd.pos - pose[:2]
                surf = np.hypot(rel[:, 0], rel[:, 1]) - crowd.radius - ROBOT_RADIUS_M
                ttc = time_to_collision(rel, crowd.vel - np.array([v * c, v * s]), crowd.radius + ROBOT_RADIUS_M)
                if ((ttc < OPERATOR.fail_ttc_s) & (surf < OPERATOR.fail_range_m)).any():
                    ended, ended_at = "fail_button", t
            if ended is not None:
                v_ref = w_ref = 0.0
        # ------------------------------------------------------------ log tick
        if log_tick:
            i = log.n
            # monitor: timeouts and time limit
            cur_remaining = planner.distance_to_goal(pose[:2])
            pos_hist.append((t, pose[0], pose[1]))
            prog_hist.append((t, cur_remaining))
            if ended is None:
                tw = MONITOR.still_window_s
                if t >= tw:
                    j = int(round((t - tw) / rawlog.TICK_S))
                    _, x0, y0 = pos_hist[j]
                    if math.hypot(pose[0] - x0, pose[1] - y0) < MONITOR.still_min_m:
                        ended, ended_at = "timeout", t
                tp = MONITOR.progress_window_s
                if ended is None and t >= tp:
                    j = int(round((t - tp) / rawlog.TICK_S))
                    if prog_hist[j][1] - cur_remaining < MONITOR.progress_min_m:
                        ended, ended_at = "timeout", t
                if ended is None and t >= time_limit - 1e-9:
                    ended, ended_at = "time_limit", t
            # truth: people and obstacles
            c, s = math.cos(pose[2]), math.sin(pose[2])
            if P:
                rel = crowd.pos - pose[:2]
                dist_c = np.hypot(rel[:, 0], rel[:, 1])
                surf = dist_c - crowd.radius - ROBOT_RADIUS_M
                j = int(np.argmin(surf))
                person_d = float(surf[j])
                ttc = float(time_to_collision(rel, crowd.vel - np.array([v * c, v * s]), crowd.radius + ROBOT_RADIUS_M).min())
                v_tow = float((rel[j] * np.array([v * c, v * s])).sum() / max(dist_c[j], 1e-6))
                near = int((surf < 2.0).sum())
                min_person = min(min_person, person_d)
            else:
                person_d, ttc, v_tow, near = np.inf, np.inf, 0.0, 0
            obst = _static_clearance(pose[:2], static_segs, static_circ) - ROBOT_RADIUS_M
            obst_all = min(obst, person_d)
            # the way ahead: how far the body could drive straight on
            front_clear = min(path_clearance(last_scan.astype(float), angles, 0.0), LASER.range_max)
            accel = (v - prev_v_tick) / rawlog.TICK_S
            prev_v_tick = v
            stopped_s = stopped_s + rawlog.TICK_S if v < OPERATOR.stopped_v else 0.0
            now = judge(
                v=v, accel=accel, person_dist=person_d, v_towards_person=v_tow, ttc=ttc,
                front_clear=front_clear, obstacle_dist=obst_all, stopped_s=stopped_s, a_max=A_V,
            )
            label = op.label(now, accel=accel, obstacle_dist=obst_all)
            events = []
            if changed:
                events.append("params")
                changed = False
            if P and person_d < OPERATOR.intimate_m and not personal_events:
                events.append("person_close")
            personal_events = P > 0 and person_d < OPERATOR.intimate_m
            if ended is not None:
                status = "end" if ended == "end" else "fail"
                events.append("goal" if ended == "end" else ended)
            else:
                status = "begin" if t < rawlog.BEGIN_S else "normal"
            f = log.f
            f["t"][i] = round(t, 6)
            f["x"][i], f["y"][i], f["theta"][i] = odom[0], odom[1], float(wrap(odom[2]))
            f["v"][i], f["w"][i] = v_meas, w_meas
            f["goal_x"][i], f["goal_y"][i] = world.goal
            f["path_remaining_m"][i] = cur_remaining
            for name in PARAMETER_NAMES:
                f[name][i] = params[name]
            f["scan_angle_min"][i] = LASER.angle_min
            f["scan_angle_increment"][i] = LASER.increment
            f["scan_range_max"][i] = LASER.range_max
            f["truth_x"][i], f["truth_y"][i], f["truth_theta"][i] = pose[0], pose[1], float(wrap(pose[2]))
            f["truth_v"][i], f["truth_w"][i] = v, w
            f["truth_nearest_person_m"][i] = person_d if P else np.nan
            f["truth_nearest_obstacle_m"][i] = obst_all
            f["truth_ttc_s"][i] = ttc if np.isfinite(ttc) else np.nan
            log.valleys[i] = n_valleys
            log.people_near[i] = near
            log.s["nd_situation"].append(situation)
            log.s["status"].append(status)
            log.s["adequacy"].append(label)
            log.s["event"].append(";".join(events))
            log.s["truth_zone"].append(world.zone_at(pose[:2]))
            log.s["truth_adequacy_now"].append(now)
            log.pp[i] = crowd.pos
            log.scan[i] = last_scan
            log.n += 1
            if ended is not None:
                break
        # ------------------------------------------------------------ physics
        if ended is not None:
            v_ref = w_ref = 0.0
            v = w = 0.0
        crowd.update(DT_S, static_segs, static_circ, pose[:2], np.array([v * math.cos(pose[2]), v * math.sin(pose[2])]), ROBOT_RADIUS_M, rng=r_people)
        v += min(max(v_ref - v, -A_V * DT_S), A_V * DT_S)
        w += min(max(w_ref - w, -A_W * DT_S), A_W * DT_S)
        th_mid = pose[2] + 0.5 * w * DT_S
        dx, dy = v * DT_S * math.cos(th_mid), v * DT_S * math.sin(th_mid)
        pose[0] += dx
        pose[1] += dy
        pose[2] = float(wrap(pose[2] + w * DT_S))
        path_len += math.hypot(dx, dy)
        n4 = r_robot.standard_normal(4)
        v_meas = v * (1 + ODOM_SCALE_STD * n4[0]) + ODOM_V_STD * n4[1]
        w_meas = w * (1 + ODOM_SCALE_STD * n4[2]) + ODOM_W_STD * n4[3]
        tm = odom[2] + 0.5 * w_meas * DT_S
        odom[0] += v_meas * DT_S * math.cos(tm)
        odom[1] += v_meas * DT_S * math.sin(tm)
        odom[2] += w_meas * DT_S
        if ended is None:
            if (k + 1) * DT_S > time_limit + 1e-9:
                # a limit between two log ticks (not a multiple of 0.4 s): nothing after it counts
                ended, ended_at = "time_limit", time_limit
            elif _static_clearance(pose[:2], static_segs, static_circ) < ROBOT_RADIUS_M or (
                P and (np.hypot(*(crowd.pos - pose[:2]).T) < crowd.radius + ROBOT_RADIUS_M).any()
            ):
                ended, ended_at = "collision", (k + 1) * DT_S
            elif math.hypot(pose[0] - world.goal[0], pose[1] - world.goal[1]) < MONITOR.goal_tolerance_m:
                ended, ended_at = "end", (k + 1) * DT_S

    df = log.frame()
    labels = df["adequacy"].to_numpy()
    success = ended == "end"
    summary = {
        "run_id": run_id,
        "status": "end" if success else "fail",
        "fail_cause": "" if success else (ended or "time_limit"),
        "duration_s": float(df["t"].iloc[-1]),
        "path_length_m": float(path_len),
        "n_rows": int(len(df)),
        "aggressive_pct": float(100 * np.mean(labels == "aggressive")),
        "shy_pct": float(100 * np.mean(labels == "shy")),
        "good_pct": float(100 * np.mean(labels == "good")),
        "n_param_changes": int(n_changes),
        "min_person_distance_m": float(min_person) if np.isfinite(min_person) else float("nan"),
        "event_time_s": float(ended_at),
    }
    if record_path is not None:
        from dbnlab.navigation.record import record_run

        record_run(df, world, record_path)
    return df, summary


def _static_clearance(p: np.ndarray, segs: np.ndarray, circles: np.ndarray) -> float:
    best = np.inf
    if len(segs):
        best = float(point_segment_distance(p[None], segs)[0].min())
    if len(circles):
        best = min(best, float((np.hypot(circles[:, 0] - p[0], circles[:, 1] - p[1]) - circles[:, 2]).min()))
    return best


# ----------------------------------------------------------------------------- many runs


def _run_task(world: World, seed_seq: np.random.SeedSequence, factory: ScheduleFactory,
              raw_dir: str | None, rec_dir: str | None, run_id: str) -> tuple[dict[str, Any], pd.DataFrame | None]:
    rng = np.random.default_rng(seed_seq)
    r_sched, r_run = rng.spawn(2)
    schedule = factory(world, r_sched)
    record_path = None if rec_dir is None else Path(rec_dir) / f"{run_id}.rrd"
    df, summary = simulate_run(world, schedule, rng=r_run, record_path=record_path, run_id=run_id)
    if raw_dir is not None:
        rawlog.write_raw_log(df, Path(raw_dir) / f"{run_id}.parquet")
        return summary, None
    return summary, df


def simulate_many(
    maps: Sequence[World | str | os.PathLike] | str | os.PathLike,
    n_runs: int,
    schedule_factory: ScheduleFactory | str,
    seed: int,
    n_jobs: int = 1,
    out: str | os.PathLike | None = None,
    *,
    record: bool = False,
    schedule_name: str | None = None,
    progress: bool = True,
) -> tuple[pd.DataFrame, list[pd.DataFrame] | None]:
    """``n_runs`` runs on each map, in parallel over runs (joblib).

    Each run's random stream is spawned from ``SeedSequence(seed)`` by its position (map order,
    then run index), so results do not depend on ``n_jobs``. ``schedule_factory`` is a
    factory ``(world, rng) -> schedule`` or a name for
    :func:`dbnlab.navigation.schedules.schedule_factory`. All maps are
    loaded and validated before any run. With ``out``, writes ``out/raw/<run_id>.parquet``,
    ``out/runs.csv`` (and ``out/runs/<run_id>.rrd`` with ``record``) and returns ``(runs,
    None)``; without, returns ``(runs, logs)`` in memory.
    """
    from joblib import Parallel, delayed
    from tqdm.auto import tqdm

    from dbnlab.navigation.world import load_maps

    if n_runs < 1:
        raise ParameterError(f"n_runs must be >= 1, got {n_runs}")
    if isinstance(maps, str | os.PathLike):
        worlds = load_maps(maps)
    else:
        worlds = [_as_world(m) for m in maps]
    factory = _named_factory(schedule_factory) if isinstance(schedule_factory, str) else schedule_factory
    name = schedule_name or getattr(factory, "name", None) or getattr(factory, "__name__", "custom")
    raw_dir = rec_dir = None
    if out is not None:
        out = Path(out)
        raw_dir = str(out / "raw")
        Path(raw_dir).mkdir(parents=True, exist_ok=True)
        if record:
            rec_dir = str(out / "runs")
            Path(rec_dir).mkdir(parents=True, exist_ok=True)
    children = np.random.SeedSequence(seed).spawn(len(worlds) * n_runs)
    tasks = []
    meta = []
    for i, wld in enumerate(worlds):
        for r in range(n_runs):
            run_id = f"{wld.name}-{r:03d}"
            tasks.append(delayed(_run_task)(wld, children[i * n_runs + r], factory, raw_dir, rec_dir, run_id))
            meta.append({"map": wld.name, "run": r, "run_id": run_id, "seed": seed, "schedule": name})
    if n_jobs == 1:
        results = [fn(*a, **kw) for fn, a, kw in tqdm(tasks, desc="simulate", disable=not progress)]
    else:
        gen = Parallel(n_jobs=n_jobs, return_as="generator")(tasks)
        results = list(tqdm(gen, total=len(tasks), desc="simulate", disable=not progress))
    rows = []
    for m, (summary, _) in zip(meta, results):
        row = dict(m)
        row.update({k: v for k, v in summary.items() if k != "run_id"})
        rows.append(row)
    order = ["map", "run", "run_id", "seed", "schedule"] + [c for c in rawlog.RUNS_COLUMNS if c not in ("map", "run", "run_id", "seed", "schedule")]
    runs = pd.DataFrame(rows)
    runs = runs[order + [c for c in runs.columns if c not in order]]
    if out is not None:
        rawlog.write_runs_table(runs, Path(out) / "runs.csv")
        return runs, None
    return runs, [df for _, df in results]


def summarize(runs: pd.DataFrame, by: str | Sequence[str] = "schedule") -> pd.DataFrame:
    """Success rate, time (successful runs) and fail causes per group of ``runs.csv`` rows."""
    g = runs.groupby(by, sort=False)
    ok = runs["status"] == "end"
    out = pd.DataFrame({
        "runs": g.size(),
        "success_pct": g.apply(lambda d: 100 * (d["status"] == "end").mean(), include_groups=False),
        "mean_time_s": runs[ok].groupby(by, sort=False)["duration_s"].mean(),
        "std_time_s": runs[ok].groupby(by, sort=False)["duration_s"].std(),
        "aggressive_pct": g["aggressive_pct"].mean(),
        "shy_pct": g["shy_pct"].mean(),
    })
    for cause in rawlog.FAIL_CAUSES:
        out[f"fail_{cause}"] = g.apply(lambda d, c=cause: int((d["fail_cause"] == c).sum()), include_groups=False)
    return out.reset_index()

