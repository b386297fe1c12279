"""Runs: determinism, the schedule hook, the monitor's failures, logs, recordings, the CLI."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pandas as pd
import pytest

from dbnlab import rawlog
from dbnlab.navigation import (
    StaticSchedule,
    load_map,
    parse_map,
    record_run,
    simulate_many,
    simulate_run,
)
from dbnlab.navigation.cli import simulate_command
from dbnlab.navigation.operator import OPERATOR, OperatorModel, judge, time_to_collision
from dbnlab.navigation.params import HAND_TUNED, PARAMETERS
from dbnlab.navigation.schedules import RandomSchedule


def test_same_seed_identical_log(tiny_map):
    world = load_map(tiny_map)
    a, sa = simulate_run(world, RandomSchedule(rng=np.random.default_rng(1)), rng=np.random.default_rng(7))
    b, sb = simulate_run(world, RandomSchedule(rng=np.random.default_rng(1)), rng=np.random.default_rng(7))
    pd.testing.assert_frame_equal(a, b)
    assert json.dumps(sa) == json.dumps(sb)
    c, _ = simulate_run(world, RandomSchedule(rng=np.random.default_rng(1)), rng=np.random.default_rng(8))
    assert not a[rawlog.scan_column_names(181)].equals(c[rawlog.scan_column_names(181)])


def test_hand_tuned_reaches_goal_and_log_follows_schema(tiny_map):
    log, summary = simulate_run(tiny_map, StaticSchedule(HAND_TUNED), rng=np.random.default_rng(0))
    rawlog.validate_raw_log(log, "tiny")
    assert summary["status"] == "end" and summary["fail_cause"] == ""
    assert log["status"].iloc[0] == "begin" and log["status"].iloc[-1] == "end"
    assert "goal" in log["event"].iloc[-1]
    assert log["path_remaining_m"].iloc[0] > log["path_remaining_m"].iloc[-1]
    assert set(log["truth_zone"]) == {"corridor"}
    for name, levels in PARAMETERS.items():
        assert set(log[name]) <= set(levels)


class _Recorder:
    """A decision-layer-like schedule: records its calls, answers off-level values."""

    def __init__(self):
        self.calls = []

    def __call__(self, log_so_far, t):
        self.calls.append((t, len(log_so_far), list(log_so_far.columns)))
        return {"size_growing": 0.01, "security_distance": 0.37, "max_v": 0.5 if t < 3 else 0.88, "max_w": 1.0, "linearity": 1.1}


def test_schedule_called_every_second_with_the_log_so_far(tiny_map):
    sched = _Recorder()
    log, summary = simulate_run(tiny_map, sched, rng=np.random.default_rng(0))
    times = [c[0] for c in sched.calls]
    np.testing.assert_allclose(times, np.arange(len(times)))
    assert [c[1] for c in sched.calls[:4]] == [0, 3, 5, 8]  # rows at t < 0, 1, 2, 3 s
    assert set(rawlog.COLUMNS) <= set(sched.calls[1][2])
    assert set(log["max_v"]) <= {0.55, 0.9}  # snapped to the levels
    assert set(log["size_growing"]) == {0.0}
    changed = log.index[log["event"].str.contains("params")]
    assert len(changed) == 1 and log.loc[changed[0], "t"] == pytest.approx(3.2)
    assert summary["n_param_changes"] == 1


def test_person_walking_into_the_robot_ends_in_fail_button_or_estop(corridor_doc):
    doc = corridor_doc(
        obstacles=[],
        people=[{"waypoints": [[6.5, 1.5], [0.5, 1.5]], "speed": 1.0, "radius": 0.25, "loop": False, "attentive": False}],
    )
    for seed in range(3):
        log, summary = simulate_run(parse_map(doc), StaticSchedule(HAND_TUNED), rng=np.random.default_rng(seed))
        assert summary["status"] == "fail"
        assert summary["fail_cause"] in ("fail_button", "estop")
        assert (log["truth_nearest_person_m"] > 0).all()  # never an overlap
        assert summary["fail_cause"] in log["event"].iloc[-1].split(";")


def test_size_growing_blocks_a_narrow_door_and_times_out(corridor_doc):
    walls = corridor_doc()["walls"] + [[4, 0, 4, 1.05], [4, 1.95, 4, 3]]  # a 0.9 m door
    doc = corridor_doc(walls=walls, obstacles=[])
    big = dict(HAND_TUNED, size_growing=max(PARAMETERS["size_growing"]))
    log, summary = simulate_run(parse_map(doc), StaticSchedule(big), rng=np.random.default_rng(0))
    assert summary["fail_cause"] == "timeout"
    assert (log["nd_situation"] == "STOP").mean() > 0.3
    assert (log["adequacy"] == "shy").mean() > 0.2
    _, ok = simulate_run(parse_map(doc), StaticSchedule(dict(HAND_TUNED, size_growing=0.0)), rng=np.random.default_rng(0))
    assert ok["status"] == "end"


def test_simulate_many_is_independent_of_n_jobs(tiny_map, tmp_path):
    r1, logs1 = simulate_many([tiny_map], 2, "random", seed=3, n_jobs=1, progress=False)
    r2, _ = simulate_many([tiny_map], 2, "random", seed=3, n_jobs=2, out=tmp_path / "o", progress=False)
    pd.testing.assert_frame_equal(r1.drop(columns=[]), rawlog.read_runs_table(tmp_path / "o" / "runs.csv"), check_dtype=False)
    disk, runs = rawlog.read_raw_dir(tmp_path / "o")
    pd.testing.assert_frame_equal(pd.concat(logs1, ignore_index=True), disk, check_dtype=False)
    assert list(runs["run_id"]) == ["tiny-000", "tiny-001"]


def test_cli_simulate_writes_logs_runs_and_recordings(tiny_map, tmp_path, capsys):
    out = tmp_path / "out"
    args = argparse.Namespace(maps=str(tiny_map.parent), runs=1, schedule="hand-tuned", seed=0, out=str(out), n_jobs=1, record=True)
    assert simulate_command(args) == 0
    logs, runs = rawlog.read_raw_dir(out)
    assert runs.loc[0, "status"] == "end" and runs.loc[0, "schedule"] == "hand-tuned"
    assert (out / "runs" / "tiny-000.rrd").exists()
    assert "success 100.0 %" in capsys.readouterr().err


def test_recording_reads_back_with_extra_timelines(tiny_map, tmp_path):
    from rerun.chunk import RrdReader

    world = load_map(tiny_map)
    log, _ = simulate_run(world, StaticSchedule(HAND_TUNED), rng=np.random.default_rng(0), max_time_s=6)
    extra = {
        "utility/best": pd.Series(np.linspace(0, 1, len(log)), index=log["t"]),
        "hidden": pd.Series(["h1"] + [""] * (len(log) - 2) + ["h2"], index=log["t"]),
    }
    path = record_run(log, world, tmp_path / "r.rrd", extra=extra)
    reader = RrdReader(str(path))
    assert [r.recording_id for r in reader.recordings()] == [str(log["run_id"].iloc[0])]
    assert reader.blueprints()
    paths = {str(ch.entity_path) for ch in reader.store().stream()}
    for p in ("/world/map/walls", "/world/robot", "/world/scan", "/params/max_v", "/signals/v", "/events", "/extra/utility/best", "/extra/hidden"):
        assert p in paths
    rows = sum(ch.num_rows for ch in reader.store().stream() if str(ch.entity_path) == "/world/robot")
    assert rows == len(log)


def test_operator_judgement_and_bias():
    base = dict(accel=0.0, v_towards_person=0.0, ttc=np.inf, front_clear=0.5, obstacle_dist=0.5, stopped_s=0.0, a_max=0.6)
    assert judge(v=0.3, person_dist=0.3, **base) == "aggressive"  # fast in the intimate zone
    assert judge(v=0.3, person_dist=2.0, **base) == "good"
    assert judge(v=0.0, person_dist=3.0, **dict(base, stopped_s=3.0, front_clear=2.0)) == "shy"
    assert judge(v=0.3, person_dist=2.0, **dict(base, ttc=1.0)) == "aggressive"
    # reaction delay: the label lags the judgement; the clutter bias labels an acceleration good at once
    op = OperatorModel(0.4, rng=np.random.default_rng(0), th=type(OPERATOR)(label_noise=0.0))
    labels = [op.label("shy", accel=0.0, obstacle_dist=0.3) for _ in range(10)]
    assert labels[-1] == "shy"
    assert op.label("shy", accel=0.5, obstacle_dist=0.3) == "good"
    op2 = OperatorModel(0.4, rng=np.random.default_rng(0), th=type(OPERATOR)(label_noise=0.0))
    out = [op2.label(x, accel=0.0, obstacle_dist=3.0) for x in ["good", "good", "aggressive", "aggressive", "aggressive"]]
    assert out == ["good", "good", "good", "good", "aggressive"]


def test_time_to_collision():
    t = time_to_collision(np.array([[2.0, 0.0], [2.0, 2.0], [0.1, 0.0]]), np.array([[-1.0, 0.0], [-1.0, 0.0], [1.0, 0.0]]), np.array([0.5, 0.5, 0.5]))
    np.testing.assert_allclose(t, [1.5, np.inf, 0.0])


def test_maps_folder_cli_refuses_unknown_schedule(tiny_map, tmp_path):
    from dbnlab.errors import ParameterError

    args = argparse.Namespace(maps=str(tiny_map.parent), runs=1, schedule="fastest", seed=0, out=str(tmp_path / "o"), n_jobs=1, record=False)
    with pytest.raises(ParameterError, match="fastest"):
        simulate_command(args)
    assert not (tmp_path / "o").exists()
    json.loads(tiny_map.read_text())


def test_release_recordings_frees_dropped_streams(tmp_path):
    """rerun keeps a dropped recording stream's threads until a sweep; release_recordings sweeps."""
    import psutil
    import rerun as rr

    from dbnlab.navigation.record import release_recordings

    proc = psutil.Process()
    release_recordings()
    before = proc.num_threads()
    for k in range(5):
        rec = rr.RecordingStream("dbnlab-test", recording_id=f"r{k}")
        rec.save(str(tmp_path / f"{k}.rrd"))
        rec.log("x", rr.Scalars(1.0))
        rec.flush()
        rec.disconnect()
        del rec
        release_recordings()
    assert proc.num_threads() - before <= 2
    assert all((tmp_path / f"{k}.rrd").stat().st_size > 0 for k in range(5))


def test_recorded_scan_points_lie_on_the_walls_and_the_robot_on_its_true_pose(tiny_map, tmp_path):
    from rerun.chunk import RrdReader

    from dbnlab.navigation.world import point_segment_distance

    world = load_map(tiny_map)
    log, _ = simulate_run(world, StaticSchedule(HAND_TUNED), rng=np.random.default_rng(0), max_time_s=4)
    path = record_run(log, world, tmp_path / "r.rrd")

    def positions(entity):
        chunks = [ch.to_record_batch() for ch in RrdReader(str(path)).store().stream() if str(ch.entity_path) == entity]
        rows = [row for rb in chunks for row in rb.column("Points2D:positions").to_pylist() if row is not None]
        return rows

    pts = np.array([p for row in positions("/world/scan") for p in row], dtype=float)
    assert len(pts) > 100
    d_wall = point_segment_distance(pts, world.segments)[0].min(axis=1)
    c = world.circles
    d_circ = (np.hypot(pts[:, None, 0] - c[:, 0], pts[:, None, 1] - c[:, 1]) - c[:, 2]).min(axis=1)
    assert np.minimum(d_wall, d_circ).max() < 0.1  # laser noise is 1.5 cm
    robot = np.array([row[0] for row in positions("/world/robot")])
    np.testing.assert_allclose(robot, log[["truth_x", "truth_y"]].to_numpy(), atol=1e-5)


def _recorded(path, entity, column):
    """The values of ``column`` logged on ``entity`` in the recording at ``path``, in frame or
    simulated-time order, with their index (None for static data)."""
    from rerun.chunk import RrdReader

    rows = []
    for ch in RrdReader(str(path)).store().stream():
        if str(ch.entity_path) != entity:
            continue
        d = ch.to_record_batch().to_pydict()
        if column not in d:
            continue
        index = d.get("frame") or d.get("sim_time") or [None] * len(d[column])
        rows += [(i, v) for i, v in zip(index, d[column]) if v is not None]
    return sorted(rows, key=lambda r: (r[0] is not None, r[0] if r[0] is not None else 0))


def test_recording_holds_the_map_the_moving_entities_and_the_series_of_the_log(corridor_doc, tmp_path):
    world = parse_map(corridor_doc(obstacles=[{"circle": [3.5, 2.2, 0.3]}, {"box": [4.5, 0.2, 5.2, 0.9]}],
                                   people=[{"waypoints": [[6, 2.5], [7, 2.5]], "speed": 0.5}]))
    short, _ = simulate_run(world, StaticSchedule(HAND_TUNED), rng=np.random.default_rng(0), max_time_s=1.5)
    log = pd.concat([short] * 12, ignore_index=True)  # 60 rows: longer than the robot's 20 s trail
    n = len(log)
    log["t"] = np.arange(n) * rawlog.TICK_S
    log["truth_x"] = 1.0 + 0.01 * np.arange(n)
    log["truth_theta"] = np.linspace(0.0, 3.0, n)
    log["truth_person_00_x"] = 6.0 + 0.02 * np.arange(n)
    log["nd_situation"] = [rawlog.ND_SITUATIONS[i % 6] for i in range(n)]
    log["adequacy"] = [rawlog.ADEQUACIES[i % 3] for i in range(n)]
    log["event"] = ""
    log.loc[7, "event"], log.loc[9, "event"] = "collision", "replanned"
    log["status"] = "run"
    log.loc[n - 1, "status"] = "end"
    extra = {"u": pd.Series(np.arange(n) / 10, index=log["t"]), "note": pd.Series(["a"] + [""] * (n - 2) + ["b"], index=log["t"])}
    path = record_run(log, world, tmp_path / "r.rrd", extra=extra, recording_id="mine")

    from rerun.chunk import RrdReader

    assert [r.recording_id for r in RrdReader(str(path)).recordings()] == ["mine"]

    def values(entity, column):
        return [v for _, v in _recorded(path, entity, column)]

    def index(entity, column):
        return [i for i, _ in _recorded(path, entity, column)]

    # the static map
    np.testing.assert_allclose(values("/world/map/walls", "LineStrips2D:strips")[0], world.segments.reshape(-1, 2, 2), atol=1e-6)
    assert len(world.segments) == 8  # 4 walls and the box's 4 edges
    np.testing.assert_allclose(values("/world/map/obstacles", "Points2D:positions")[0], [[3.5, 2.2]], atol=1e-6)
    np.testing.assert_allclose(values("/world/map/obstacles", "Points2D:radii")[0], [0.3], atol=1e-6)
    np.testing.assert_allclose(values("/world/map/boxes", "Boxes2D:centers")[0], [[4.85, 0.55]], atol=1e-6)
    np.testing.assert_allclose(values("/world/map/boxes", "Boxes2D:half_sizes")[0], [[0.35, 0.35]], atol=1e-6)
    assert values("/world/map/zones", "Boxes2D:labels") == [["corridor"]]
    np.testing.assert_allclose(values("/world/map/goal", "Points2D:positions")[0], [[6.0, 1.5]], atol=1e-6)
    # the robot on its true pose, its heading and trail
    xy = log[["truth_x", "truth_y"]].to_numpy()
    th = log["truth_theta"].to_numpy()
    assert index("/world/robot", "Points2D:positions") == list(range(n))
    np.testing.assert_allclose([p[0] for p in values("/world/robot", "Points2D:positions")], xy, atol=1e-5)
    np.testing.assert_allclose(np.concatenate(values("/world/robot", "Points2D:radii")), np.full(n, 0.27), atol=1e-6)
    np.testing.assert_allclose([v[0] for v in values("/world/robot/heading", "Arrows2D:vectors")],
                               0.5 * np.column_stack([np.cos(th), np.sin(th)]), atol=1e-5)
    trails = values("/world/robot/trail", "LineStrips2D:strips")
    assert len(trails) == n - 1 and len(trails[-1][0]) == 20.0 / 0.4 + 1
    np.testing.assert_allclose(trails[-1][0], xy[n - 51:], atol=1e-5)
    assert len(trails[4][0]) == 6
    # people: true positions, 5 s trails
    pxy = log[["truth_person_00_x", "truth_person_00_y"]].to_numpy()
    np.testing.assert_allclose([p[0] for p in values("/world/people", "Points2D:positions")], pxy, atol=1e-5)
    np.testing.assert_allclose(np.concatenate(values("/world/people", "Points2D:radii")), np.full(n, 0.25), atol=1e-6)
    ptrails = values("/world/people/trails", "LineStrips2D:strips")
    np.testing.assert_allclose(ptrails[-1][0], pxy[n - 13:], atol=1e-5)
    # the series on the simulated-time timeline
    t = [i.total_seconds() for i in index("/params/max_v", "Scalars:scalars")]
    np.testing.assert_allclose(t, log["t"], atol=1e-9)
    for name in PARAMETERS:
        np.testing.assert_allclose(np.concatenate(values(f"/params/{name}", "Scalars:scalars")), log[name])
    for entity, col in (("v", "v"), ("nd_valleys", "nd_valleys"), ("nearest_person_m", "truth_nearest_person_m")):
        np.testing.assert_allclose(np.concatenate(values(f"/signals/{entity}", "Scalars:scalars")), log[col].astype(float))
    np.testing.assert_array_equal(np.concatenate(values("/signals/nd_situation", "Scalars:scalars")), np.arange(n) % 6)
    np.testing.assert_array_equal(np.concatenate(values("/signals/adequacy", "Scalars:scalars")), np.arange(n) % 3)
    assert values("/signals/adequacy", "SeriesLines:names") == [["adequacy (good, aggressive, shy)"]]
    # events: failures warn, the final status closes the log
    assert values("/events", "TextLog:text") == [["collision"], ["replanned"], ["status end"]]
    assert values("/events", "TextLog:level") == [["WARN"], ["INFO"], ["INFO"]]
    assert index("/events", "TextLog:text")[:2] == [7, 9]
    # the extra series: numbers as scalars, non-empty strings as text
    np.testing.assert_allclose(np.concatenate(values("/extra/u", "Scalars:scalars")), np.arange(n) / 10)
    assert values("/extra/note", "TextLog:text") == [["a"], ["b"]]


def test_recording_an_empty_log_calls_the_extra_logger(tiny_map, tmp_path):
    import rerun as rr

    world = load_map(tiny_map)
    log, _ = simulate_run(world, StaticSchedule(HAND_TUNED), rng=np.random.default_rng(0), max_time_s=1.0)
    path = record_run(log.iloc[:0], world, tmp_path / "e.rrd", extra=lambda rec: rec.log("mine/x", rr.TextLog("hello")))
    from rerun.chunk import RrdReader

    assert [r.recording_id for r in RrdReader(str(path)).recordings()] == ["run"]
    assert [v for _, v in _recorded(path, "/mine/x", "TextLog:text")] == [["hello"]]
    assert _recorded(path, "/world/robot", "Points2D:positions") == []
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_goal_reached_after_the_time_limit_does_not_count(tiny_map):
    """The limit is kept to the 0.1 s physics step, not to the 0.4 s log tick after it: with a
    limit just before the moment hand-tuned reaches the goal, the run fails at the limit."""
    doc = json.loads(tiny_map.read_text())
    _, ok = simulate_run(parse_map(doc), StaticSchedule(HAND_TUNED), rng=np.random.default_rng(0))
    assert ok["status"] == "end"
    arrive = ok["event_time_s"]
    for limit in (arrive - 0.05, arrive - 0.1, arrive - 0.15):
        _, late = simulate_run(parse_map({**doc, "time_limit_s": limit}), StaticSchedule(HAND_TUNED),
                               rng=np.random.default_rng(0))
        assert (late["status"], late["fail_cause"]) == ("fail", "time_limit"), limit
        assert late["event_time_s"] == pytest.approx(limit)
        assert late["duration_s"] < limit + rawlog.TICK_S + 1e-9
    # a limit at the very step of arrival still lets it count
    _, just = simulate_run(parse_map({**doc, "time_limit_s": arrive}), StaticSchedule(HAND_TUNED),
                           rng=np.random.default_rng(0))
    assert just["status"] == "end" and just["event_time_s"] == arrive


def test_a_map_far_from_the_origin_is_recorded_relative_to_its_bounds_corner(corridor_doc, tmp_path):
    """rerun keeps positions as 32-bit floats: at a UTM northing (4,000 km) they resolve 0.25 m.
    A map beyond 10 km of the origin is recorded relative to its bounds' lower corner, to the
    millimetre, and the recording says so; a map near the origin keeps its own frame."""
    from dbnlab.navigation.record import recording_origin

    dx, dy = 500_000.0, 4_000_000.0
    doc = corridor_doc(people=[{"waypoints": [[7.4, 0.5]], "speed": 0.0, "radius": 0.25}])
    assert recording_origin(parse_map(doc)).tolist() == [0.0, 0.0]
    far = json.loads(json.dumps(doc))
    far["bounds"] = [doc["bounds"][0] + dx, doc["bounds"][1] + dy, doc["bounds"][2] + dx, doc["bounds"][3] + dy]
    far["walls"] = [[w[0] + dx, w[1] + dy, w[2] + dx, w[3] + dy] for w in doc["walls"]]
    far["obstacles"] = [{"circle": [o["circle"][0] + dx, o["circle"][1] + dy, o["circle"][2]]} for o in doc["obstacles"]]
    far["people"][0]["waypoints"] = [[7.4 + dx, 0.5 + dy]]
    far["start"] = [doc["start"][0] + dx, doc["start"][1] + dy, 0.0]
    far["goal"] = [doc["goal"][0] + dx, doc["goal"][1] + dy]
    far["zones"] = [{"type": "corridor", "box": [dx, dy, 8 + dx, 3 + dy]}]
    world = parse_map(far)
    origin = recording_origin(world)
    assert origin.tolist() == [dx, dy]
    log, _ = simulate_run(world, StaticSchedule(HAND_TUNED), rng=np.random.default_rng(0), max_time_s=4)
    path = record_run(log, world, tmp_path / "far.rrd")
    robot = np.array([v[0] for _, v in _recorded(path, "/world/robot", "Points2D:positions")])
    np.testing.assert_allclose(robot + origin, log[["truth_x", "truth_y"]].to_numpy(), rtol=0, atol=1e-3)
    person = np.array([v[0] for _, v in _recorded(path, "/world/people", "Points2D:positions")])
    truth = log[["truth_person_00_x", "truth_person_00_y"]].to_numpy()
    np.testing.assert_allclose(person + origin, truth, rtol=0, atol=1e-3)
    walls = np.array(_recorded(path, "/world/map/walls", "LineStrips2D:strips")[0][1])
    np.testing.assert_allclose(walls.reshape(-1, 4), np.asarray(doc["walls"], dtype=float), atol=1e-6)
    [(_, note)] = _recorded(path, "/world/origin", "TextDocument:text")
    assert "500000.000, 4000000.000" in str(note)
