"""Maps: validation before any run, clear errors naming the file, nothing written."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from dbnlab.errors import MapError
from dbnlab.navigation.cli import simulate_command
from dbnlab.navigation.generator import generate_map
from dbnlab.navigation.world import load_map, load_maps, parse_map


def _write(tmp_path, doc, name="bad.json"):
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return p


def _doc(**over):
    doc = {
        "format": "dbnlab-map/1",
        "name": "tiny",
        "bounds": [0, 0, 8, 3],
        "walls": [[0, 0, 8, 0], [8, 0, 8, 3], [8, 3, 0, 3], [0, 3, 0, 0]],
        "obstacles": [{"circle": [3.5, 2.2, 0.3]}],
        "start": [1.0, 1.5, 0.0],
        "goal": [6.0, 1.5],
        "time_limit_s": 40,
    }
    doc.update(over)
    return doc


corridor_doc = _doc


@pytest.mark.parametrize(
    "doc, match",
    [
        ("{not json", "not valid JSON"),
        (corridor_doc(format="dbnlab-map/9"), "unknown format"),
        ({k: v for k, v in corridor_doc().items() if k != "goal"}, "missing key 'goal'"),
        (corridor_doc(start=[float("nan"), 1.5, 0.0]), r"start\[0\] is nan"),
        (corridor_doc(obstacles=[{"circle": [3, 1, -0.2]}]), "radius -0.2 must be positive"),
        (corridor_doc(people=[{"waypoints": [[2, 1]], "radius": -1}]), r"people\[0\].radius"),
        (corridor_doc(start=[3.5, 2.2, 0.0]), "start .* inside or within the robot radius"),
        (corridor_doc(goal=[9.5, 1.5]), "goal .* outside the bounds"),
        (corridor_doc(start=[-3, 1.5, 0]), "start .* outside the bounds"),
        (corridor_doc(walls=corridor_doc()["walls"] + [[4, 0, 4, 3]]), "unreachable"),
        (corridor_doc(walls=[[0, 0, 1, 0]] * 100_000), "more than the limit"),
        (corridor_doc(bounds=[0, 0, 1e5, 3]), "larger than"),
        (corridor_doc(time_limit_s=-5), "time_limit_s"),
        (corridor_doc(zones=[{"type": "lake", "box": [0, 0, 1, 1]}]), "zones.*unknown"),
        (corridor_doc(colour="red"), "unknown key"),
        ([1, 2, 3], "JSON object"),
    ],
)
def test_malformed_maps_are_refused_naming_the_file(tmp_path, doc, match):
    p = _write(tmp_path, doc)
    with pytest.raises(MapError, match=match) as err:
        load_map(p)
    assert str(p) in str(err.value)


def _pocket(x0, y0, x1, y1):
    return [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]]


def test_a_goal_walled_into_a_pocket_is_refused_as_unreachable(tmp_path):
    # 0.6 m x 0.6 m walls round the goal: the goal keeps the robot's radius from them, but the
    # planner's nearest free cell is outside the pocket, where no run can end
    walls = corridor_doc()["walls"] + _pocket(5.7, 1.2, 6.3, 1.8)
    p = _write(tmp_path, corridor_doc(walls=walls))
    with pytest.raises(MapError, match=r"goal \[6.0, 1.5\] unreachable .* beyond the goal tolerance") as err:
        load_map(p)
    assert str(p) in str(err.value)


def test_a_goal_near_walls_but_open_loads_and_is_planned_to():
    # the goal 0.29 m from two walls: too near them for the planner's cells, within reach of one
    world = parse_map(corridor_doc(goal=[7.71, 2.71]))
    assert world.planner.distance_to_goal(world.start[:2]) == pytest.approx(6.9, abs=0.3)


def _door(width):
    """The corridor with a wall across it at x = 5 and a door of ``width`` m in the middle."""
    return corridor_doc(walls=corridor_doc()["walls"] + [[5, 0, 5, 1.5 - width / 2], [5, 1.5 + width / 2, 5, 3]])


def test_a_door_too_narrow_for_the_planner_is_refused_naming_the_clearance_it_needs(tmp_path):
    # 0.75 m: wider than the robot (0.54 m), narrower than the planner's 2 x 0.33 m on this grid
    p = _write(tmp_path, _door(0.75))
    with pytest.raises(MapError, match=r"unreachable .* no path keeps 0.33 m .* a door needs 0.6 to 0.8 m"):
        load_map(p)
    assert parse_map(_door(0.85)).planner.distance_to_goal(np.array([1.0, 1.5])) < 6


@pytest.mark.parametrize(
    "people, match",
    [
        ([{"waypoints": [[1.0, 1.5]]}], r"people\[0\] starts at \[1.0, 1.5\], on the robot at the start"),
        ([{"waypoints": [[2, 2.5]]}, {"waypoints": [[1.3, 1.9], [7, 1.5]]}], r"people\[1\] starts at .* 0.50 m apart"),
        ([{"waypoints": [[6.1, 1.5]], "attentive": False}], r"goal \[6.0, 1.5\] within the robot radius of people\[0\]"),
        ([{"waypoints": [[6, 1.5], [2, 1.5]], "speed": 0, "attentive": False}], r"people\[0\], who stands"),
    ],
)
def test_a_person_on_the_robot_at_the_start_or_unmoving_on_the_goal_is_refused(tmp_path, people, match):
    p = _write(tmp_path, corridor_doc(people=people))
    with pytest.raises(MapError, match=match) as err:
        load_map(p)
    assert str(p) in str(err.value)


def test_people_crossing_the_start_or_making_way_at_the_goal_load():
    crossing = {"waypoints": [[1.0, 0.4], [1.0, 2.6]], "loop": False}  # starts 1.1 m from the robot
    stander = {"waypoints": [[6.0, 1.5]]}  # on the goal, but attentive: makes way
    world = parse_map(corridor_doc(people=[crossing, stander]))
    assert len(world.people) == 2


def test_the_planner_of_a_large_open_map_peaks_below_400_bytes_a_cell():
    # the planner graph holds 8 edges a cell; a 200 m x 200 m map has 4 million cells
    import tracemalloc

    from dbnlab.navigation.world import build_planner

    world = parse_map(corridor_doc(bounds=[0, 0, 40, 40], walls=[[0, 0, 40, 0], [40, 0, 40, 40], [40, 40, 0, 40], [0, 40, 0, 0]],
                                   obstacles=[], goal=[39.0, 39.0]))
    tracemalloc.start()
    try:
        planner = build_planner(world)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert planner.shape == (400, 400)
    assert peak / (400 * 400) < 400


def _shifted(doc, d):
    """``doc`` moved by ``d`` metres along both axes."""
    doc = json.loads(json.dumps(doc))
    doc["bounds"] = [v + d for v in doc["bounds"]]
    doc["walls"] = [[v + d for v in w] for w in doc["walls"]]
    doc["obstacles"] = [{"circle": [o["circle"][0] + d, o["circle"][1] + d, o["circle"][2]]} for o in doc["obstacles"]]
    doc["start"] = [doc["start"][0] + d, doc["start"][1] + d, doc["start"][2]]
    doc["goal"] = [v + d for v in doc["goal"]]
    return doc


@pytest.mark.parametrize(
    "doc, match",
    [  # before: an allocation of 298 GiB, a ValueError from numpy, and runs that all timed out
        (corridor_doc(walls=corridor_doc()["walls"] + [[-1e9, 2.8, 1e9, 2.8]]), r"walls\[4\] reaches \[-1000000000.0, 2.8\]"),
        (corridor_doc(obstacles=[{"box": [-1e300, -1e300, 1e300, -1]}]), r"obstacles\[0\].box reaches .* outside the bounds"),
        (_shifted(corridor_doc(), 1e15), r"bounds .* more than 1e\+08 m from the origin"),
    ],
)
def test_geometry_far_outside_the_bounds_or_far_from_the_origin_is_refused(tmp_path, doc, match):
    p = _write(tmp_path, doc)
    with pytest.raises(MapError, match=match) as err:
        load_map(p)
    assert str(p) in str(err.value)


def test_a_map_far_from_the_origin_plans_as_at_the_origin():
    # 10^7 m (a geographic grid's northing) and walls that pass the bounds by a few metres
    walls = corridor_doc()["walls"] + [[-5, 2.8, 13, 2.8]]
    near = parse_map(corridor_doc(walls=walls))
    far = parse_map(_shifted(corridor_doc(walls=walls), 1e7))
    start = near.start[:2]
    assert far.planner.distance_to_goal(start + 1e7) == pytest.approx(near.planner.distance_to_goal(start), abs=0.2)


def test_simulate_writes_nothing_when_one_map_is_bad(tmp_path):
    maps = tmp_path / "maps"
    maps.mkdir()
    _write(maps, corridor_doc(), "a.json")
    _write(maps, corridor_doc(name="b", obstacles=[{"circle": [3, 1, float("inf")]}]), "b.json")
    out = tmp_path / "out"
    args = argparse.Namespace(maps=str(maps), runs=1, schedule="random", seed=0, out=str(out), n_jobs=1, record=False)
    with pytest.raises(MapError, match="b.json"):
        simulate_command(args)
    assert not out.exists()


def test_duplicate_map_names_are_refused(tmp_path):
    _write(tmp_path, corridor_doc(), "a.json")
    _write(tmp_path, corridor_doc(), "b.json")
    with pytest.raises(MapError, match="already used"):
        load_maps(tmp_path)


def test_maps_of_a_folder_load_in_file_name_order_and_a_duplicate_names_the_first_file(tmp_path):
    (tmp_path / "set").mkdir()
    for i in (3, 0, 4, 1, 2):
        _write(tmp_path / "set", corridor_doc(name=f"m{i}"), f"m{i}.json")
    assert [w.name for w in load_maps(tmp_path / "set")] == ["m0", "m1", "m2", "m3", "m4"]
    _write(tmp_path / "set", corridor_doc(name="m1"), "z.json")
    with pytest.raises(MapError, match=r"z.json: map name 'm1' already used by .*m1.json"):
        load_maps(tmp_path / "set")


def test_generated_maps_are_valid_and_annotated():
    for seed in range(3):
        doc = generate_map(rng=np.random.default_rng(seed), name=f"g{seed}")
        world = parse_map(doc)
        kinds = {z.type for z in world.zones}
        assert {"room", "corridor", "clutter", "crowd", "door"} <= kinds
        assert world.planner.distance_to_goal(world.start[:2]) > 10
        for dx, dy, w in ((z.box[0] + 0.6, (z.box[1] + z.box[3]) / 2, z.box[3] - z.box[1] - 0.4) for z in world.zones if z.type == "door"):
            assert 1.0 - 1e-3 <= w <= 1.6 + 1e-3
            standing = [p.waypoints[0] for p in world.people if len(p.waypoints) == 1]
            assert all(np.hypot(s[0] - dx, s[1] - dy) > 1.0 for s in standing)


def test_committed_maps_load():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "data" / "maps"
    train, test = load_maps(root / "train"), load_maps(root / "test")
    assert len(train) + len(test) >= 12 and len(test) >= 4
    assert not {w.name for w in train} & {w.name for w in test}


_WALLS = corridor_doc()["walls"]


@pytest.mark.parametrize(
    "doc, match",
    [
        ({k: v for k, v in corridor_doc().items() if k != "format"}, r"missing key 'format' \(expected 'dbnlab-map/1'\)"),
        (corridor_doc(bounds=[0, 3, 8, 0]), r"bounds \[0, 3, 8, 0\] must be \[x0, y0, x1, y1\] with x1 > x0 and y1 > y0"),
        (corridor_doc(bounds=[0, 0, 8, 250]), r"bounds \[0, 0, 8, 250\] larger than 200.0 m"),
        (corridor_doc(bounds=[0, 2e8, 8, 2e8 + 3]), r"bounds .* more than 1e\+08 m from the origin"),
        (corridor_doc(walls=_WALLS + [[2, 2, 2, 2]]), r"walls\[4\] has zero length"),
        (corridor_doc(walls=_WALLS + [[1, 2.8, 1e9, 2.8]]), r"walls\[4\] reaches \[1000000000.0, 2.8\]"),
        (corridor_doc(walls=_WALLS + [[1, -1e9, 1, 2.8]]), r"walls\[4\] reaches \[1.0, -1000000000.0\]"),
        (corridor_doc(obstacles=[{"circle": [3.5, 2.2, 0.3], "box": [1, 1, 2, 2]}]), r"obstacles\[0\] must be \{'circle'"),
        (corridor_doc(obstacles=[{"circle": [3.5, 2.2, 0]}]), r"obstacles\[0\].circle radius 0.0 must be positive"),
        (corridor_doc(obstacles=[{"circle": [3.5, 2.2, 10.5]}]), r"obstacles\[0\].circle radius 10.5 larger than 10 m"),
        (corridor_doc(obstacles=[{"box": [2, 2, 3, 1]}]), r"obstacles\[0\].box \[2.0, 2.0, 3.0, 1.0\] must be"),
        (corridor_doc(people=[{"waypoints": [[5, 1]], "colour": "red"}]), r"people\[0\]: unknown key\(s\) \['colour'\]"),
        (corridor_doc(people=[{"speed": 1}]), r"people\[0\]: missing key 'waypoints'"),
        (corridor_doc(people=[{"waypoints": []}]), r"people\[0\].waypoints is empty"),
        (corridor_doc(people=[{"waypoints": [[5, 1], [9, 1]]}]), r"people\[0\].waypoints\[1\] \[9.0, 1.0\] outside the bounds"),
        (corridor_doc(people=[{"waypoints": [[5, 1]], "speed": 3.5}]), r"people\[0\].speed 3.5 outside \[0, 3\] m/s"),
        (corridor_doc(people=[{"waypoints": [[5, 1]], "radius": 0}]), r"people\[0\].radius 0.0 must be in \(0, 1\] m"),
        (corridor_doc(people=[{"waypoints": [[5, 1]], "pause_s": -0.5}]), r"people\[0\].pause_s -0.5 must be >= 0"),
        (corridor_doc(people=[{"waypoints": [[5, 1]], "notice_m": -0.5}]), r"people\[0\].notice_m -0.5 must be >= 0"),
        (corridor_doc(people=[{"waypoints": [[5, 1]], "loop": "yes"}]), r"people\[0\].loop must be true or false"),
        (corridor_doc(people=[{"waypoints": [[5, 1]], "attentive": 1}]), r"people\[0\].attentive must be true or false"),
        (corridor_doc(zones=[{"type": "room", "box": [0, 0, 1, 1], "name": "hall"}]),
         r"zones\[0\]: unknown key\(s\) \['name'\] \(a zone is \{'type'"),
        (corridor_doc(zones=[{"box": [0, 0, 1, 1]}]), r"zones\[0\]: missing key\(s\) \['type'\]"),
        (corridor_doc(zones=[["room", [0, 0, 1, 1]]]), r"zones\[0\] must be \{'type'"),
        (corridor_doc(zones=[{"type": "room", "box": [0, 1, 1, 0]}]), r"zones\[0\].box \[0.0, 1.0, 1.0, 0.0\] must have x1 > x0"),
        (corridor_doc(time_limit_s=3601), r"time_limit_s 3601.0 outside \(0, 3600.0\]"),
        (corridor_doc(walls=[], start=[0.1, 1.5, 0.0]), r"start \[0.1, 1.5\] outside the bounds"),
        (corridor_doc(goal=[3.5, 1.75]), r"goal \[3.5, 1.75\] inside or within the robot radius .* \(clearance 0.15 m\)"),
        (corridor_doc(people=[{"waypoints": [[6.5, 1.5]], "attentive": False}]), r"people\[0\], who stands .* clearance 0.25 m"),
        (corridor_doc(walls=_WALLS + [[2, 0, 2, 3]]), r"goal \[6.0, 1.5\] unreachable from start \[1.0, 1.5\]: no path"),
        (corridor_doc(start=[True, 1.5, 0.0]), r"start\[0\] must be a number, got True"),
        (corridor_doc(start=[1.0, 1.5]), r"start must be a list of 3 numbers, got \[1.0, 1.5\]"),
        (corridor_doc(walls="none"), r"walls must be a list, got str"),
        (corridor_doc(people=[{"waypoints": [[5, 1]]}] * 65), r"people has 65 entries, more than the limit of 64"),
        (corridor_doc(people=[{"waypoints": [[5, 1]] * 65}]), r"people\[0\].waypoints has 65 entries, more than the limit of 64"),
        (corridor_doc(zones=[{"type": "room", "box": [0, 0, 1, 1]}] * 501), r"zones has 501 entries, more than the limit of 500"),
        (corridor_doc(people=[[5, 1]]), r"people\[0\] must be an object"),
        (corridor_doc(people=[{"waypoints": [[5, 1], [3.6, 2.1]]}]),
         r"people\[0\].waypoints\[1\] \[3.6, 2.1\] inside an obstacle or on a wall"),
        (corridor_doc(obstacles=[{"box": [4, 0.5, 5, 1]}], people=[{"waypoints": [[4.5, 0.7]]}]),
         r"people\[0\].waypoints\[0\] \[4.5, 0.7\] inside an obstacle"),
        (corridor_doc(people=[{"waypoints": [[5, 1], [5, 3]]}]), r"people\[0\].waypoints\[1\] \[5.0, 3.0\] inside an obstacle or on a wall"),
    ],
)
def test_each_malformed_key_is_refused_with_its_name_and_value(doc, match):
    with pytest.raises(MapError, match=match) as err:
        parse_map(doc, where="m.json")
    assert str(err.value).startswith("m.json: ")


def test_a_person_gets_the_documented_defaults():
    world = parse_map(corridor_doc(people=[{"waypoints": [[5, 1]]}]))
    (p,) = world.people
    np.testing.assert_array_equal(p.waypoints, [[5.0, 1.0]])
    assert (p.speed, p.radius, p.loop, p.pause_s, p.attentive, p.notice_m) == (0.8, 0.25, True, 0.0, True, 3.0)


def test_files_that_are_not_maps_are_refused_naming_the_fault(tmp_path):
    from dbnlab.navigation.world import map_files

    p = tmp_path / "latin1.json"
    p.write_bytes(b'{"name": "caf\xe9"}')
    with pytest.raises(MapError, match=r"latin1.json: not a UTF-8 text file"):
        load_map(p)
    with pytest.raises(MapError, match=r"not valid JSON \(Expecting value at line 2, column 8\)"):
        load_map(_write(tmp_path, '{\n  "a": }'))
    with pytest.raises(MapError, match=r"absent.json: no such map file$"):
        load_map(tmp_path / "absent.json")
    with pytest.raises(MapError, match=r"no such map file or folder"):
        map_files(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(MapError, match=r"empty: no \*.json map files in this folder"):
        map_files(tmp_path / "empty")
    assert map_files(p) == [p]


def test_zone_at_prefers_doors_then_the_first_zone_listed():
    zones = [{"type": "room", "box": [0, 0, 4, 3]}, {"type": "corridor", "box": [2, 0, 8, 1]}, {"type": "door", "box": [2.5, 0, 3, 3]}]
    world = parse_map(corridor_doc(zones=zones))
    at = {xy: world.zone_at(np.array(xy)) for xy in [(1, 2), (3.5, 0.5), (2.7, 2), (6, 2), (6, 0.5), (4, 3)]}
    assert at == {(1, 2): "room", (3.5, 0.5): "room", (2.7, 2): "door", (6, 2): "", (6, 0.5): "corridor", (4, 3): "room"}


def test_planner_cells_centres_distances_and_paths():
    world = parse_map(corridor_doc())
    pl = world.planner
    assert pl.shape == (30, 80) and pl.res == 0.1
    assert pl.cell(np.array([0.05, 0.05])) == 0
    assert pl.cell(np.array([-5.0, -5.0])) == 0
    assert pl.cell(np.array([0.25, 0.15])) == 80 + 2
    assert pl.cell(np.array([100.0, 100.0])) == 30 * 80 - 1
    np.testing.assert_allclose(pl.cell_center(0), [0.05, 0.05])
    np.testing.assert_allclose(pl.cell_center(np.array([82, 2399])), [[0.25, 0.15], [7.95, 2.95]])
    # the goal (6.0, 1.5) lies in the cell centred at (6.05, 1.55), where the path ends
    assert pl.distance_to_goal(world.goal) == pytest.approx(0.05 * math.sqrt(2))
    assert pl.distance_to_goal(world.start[:2]) == pytest.approx(5.0 + 0.05 * math.sqrt(2))
    full = pl.path_from(world.start[:2], 1e6)
    np.testing.assert_allclose(full[[0, -1]], [[1.05, 1.55], [6.05, 1.55]])
    part = pl.path_from(world.start[:2], 1.0)
    assert len(part) == 11  # ten 0.1 m steps along the straight corridor
    np.testing.assert_allclose(part[[0, -1]], [[1.05, 1.55], [2.05, 1.55]])


def test_line_free_ignores_the_first_30_cm_and_sees_obstacles():
    pl = parse_map(corridor_doc()).planner
    # from 0.35 m off the bottom wall (less clearance than the line needs) up and across the pillar
    free = pl.line_free(np.array([1.0, 0.35]), np.array([[1.0, 1.5], [3.5, 2.2]]))
    assert free.tolist() == [True, False]


def test_geometry_helpers_exact_values():
    from dbnlab.navigation.world import box_edges, point_segment_distance, static_clearance

    np.testing.assert_array_equal(box_edges(np.array([[0.0, 0.0, 2.0, 1.0]])), [[0, 0, 2, 0], [2, 0, 2, 1], [2, 1, 0, 1], [0, 1, 0, 0]])
    assert box_edges(np.zeros((0, 4))).shape == (0, 4)
    d, closest = point_segment_distance(np.array([[3.0, 1.0], [1.0, 2.0]]), np.array([[0.0, 0.0, 2.0, 0.0]]))
    np.testing.assert_allclose(d, [[math.sqrt(2)], [2.0]])
    np.testing.assert_allclose(closest, [[[2.0, 0.0]], [[1.0, 0.0]]])
    none, circle = np.zeros((0, 4)), np.array([[3.5, 2.2, 0.3]])
    box = np.array([[0.0, 0.0, 4.0, 4.0]])
    assert static_clearance(np.array([2.0, 2.0]), box_edges(box), np.zeros((0, 3)), box) == 0.0  # inside the box
    assert static_clearance(np.array([3.5, 2.2]), none, circle, np.zeros((0, 4))) == 0.0  # inside the circle
    assert static_clearance(np.array([3.5, 3.0]), none, circle, np.zeros((0, 4))) == pytest.approx(0.5)


def test_occupancy_marks_the_border_circles_and_boxes():
    from dbnlab.navigation.world import occupancy

    world = parse_map(corridor_doc(walls=[], obstacles=[{"circle": [3.5, 2.2, 0.3]}, {"box": [4.5, 0.2, 5.2, 0.9]}]))
    occ, origin = occupancy(world)
    assert occ.shape == (30, 80)
    np.testing.assert_array_equal(origin, [0.0, 0.0])
    assert occ[0].all() and occ[-1].all() and occ[:, 0].all() and occ[:, -1].all()
    assert not occ[1, 1] and not occ[15, 10]

    def at(x, y):
        return bool(occ[int(y / 0.1), int(x / 0.1)])

    # cell centres 0.25 m (inside) and 0.45 m (outside) from the circle's centre; in and out of the box
    assert (at(3.75, 2.25), at(3.95, 2.25), at(4.85, 0.55), at(5.35, 0.55), at(4.35, 0.55)) == (True, False, True, False, False)


def _furniture(doc):
    """Centres and radii (a box's half diagonal) of a map document's obstacles."""
    out = [tuple(o["circle"]) for o in doc["obstacles"] if "circle" in o]
    for o in doc["obstacles"]:
        if "box" in o:
            x0, y0, x1, y1 = o["box"]
            out.append(((x0 + x1) / 2, (y0 + y1) / 2, math.hypot(x1 - x0, y1 - y0) / 2))
    return np.array(out, dtype=float).reshape(-1, 3)


def test_generated_layouts_keep_their_documented_geometry():
    from dbnlab.navigation.world import static_clearance

    notices, crowd_standers = [], 0
    for seed in [*range(10), *range(100, 110)]:
        doc = generate_map(rng=np.random.default_rng(seed), name=f"g{seed}")
        world = parse_map(doc)
        zones = [z for z in doc["zones"] if z["type"] != "door"]
        kinds = [z["type"] for z in zones]
        assert sorted(kinds) == ["clutter", "corridor", "crowd", "room"]
        assert doc["description"] == "generated: " + " -> ".join(kinds)
        # zones chained along x from 0, sizes within their ranges
        assert zones[0]["box"][0] == 0.0
        for a, b in zip(zones, zones[1:]):
            assert a["box"][2] == pytest.approx(b["box"][0], abs=2e-3)
        for z in zones:
            x0, y0, x1, y1 = z["box"]
            lo_l, hi_l, lo_h, hi_h = {"corridor": (6, 10, 2.6, 3.2), "clutter": (5.5, 8, 5, 7)}.get(z["type"], (5.5, 8, 6, 8))
            assert lo_l - 2e-3 <= x1 - x0 <= hi_l + 2e-3 and lo_h - 2e-3 <= y1 - y0 <= hi_h + 2e-3
        last = zones[-1]["box"]
        assert doc["bounds"] == [-0.5, -0.5, pytest.approx(last[2] + 0.5, abs=2e-3), 8.5]
        first = zones[0]["box"]
        assert [0.0, first[1], 0.0, first[3]] in doc["walls"]  # the first zone's far wall
        start, goal = doc["start"], doc["goal"]
        assert start == [pytest.approx(first[0] + 0.8, abs=2e-3), pytest.approx((first[1] + first[3]) / 2, abs=2e-3), 0.0]
        assert goal[0] == pytest.approx(last[2] - 1.0, abs=2e-3) and last[1] + 1 - 2e-3 <= goal[1] <= last[3] - 1 + 2e-3
        length = math.hypot(goal[0] - start[0], goal[1] - start[1])
        assert abs(doc["time_limit_s"] - min(300, max(90, round(length / 0.18)))) <= 1
        # doors: 1.2 m deep annotations centred on the zone boundaries
        doors = [z["box"] for z in doc["zones"] if z["type"] == "door"]
        assert len(doors) == 3
        door_pts = np.array([((d[0] + d[2]) / 2, (d[1] + d[3]) / 2) for d in doors])
        for d, a in zip(doors, zones):
            assert d[2] - d[0] == pytest.approx(1.2, abs=2e-3) and (d[0] + d[2]) / 2 == pytest.approx(a["box"][2], abs=2e-3)
        # people: walkers start over 2.5 m from the robot and keep 1 m from doors; standers keep
        # 1 m from the static shortest path (it starts at the robot) and 0.5 m from furniture and walls
        path = world.planner.path_from(world.start[:2], 1e6)
        for p in doc["people"]:
            wps = np.array(p["waypoints"], dtype=float)
            if len(wps) > 1:
                assert np.hypot(*(wps[0] - start[:2])) > 2.5
                assert np.hypot(*(wps[:, None, :] - door_pts[None]).transpose(2, 0, 1)).min() >= 1.0 - 1e-3
            else:
                assert np.hypot(*(path - wps[0]).T).min() >= 1.0
                assert static_clearance(wps[0], world.segments, world.circles, world.boxes) >= 0.5
                crowd_standers += world.zone_at(wps[0]) == "crowd"
            if "notice_m" in p:
                notices.append((p["notice_m"], p["speed"]))
        # furniture: room pillars off the start's line; clutter gaps of at least MIN_GAP_M, 1.3 m from doors and goal
        furn = _furniture(doc)
        in_zone = [world.zone_at(c[:2]) for c in furn]
        for c, z in zip(furn, in_zone):
            if z == "room":
                assert abs(c[1] - start[1]) > 0.8
        clutter = furn[[z == "clutter" for z in in_zone]]
        keep_free = np.vstack([door_pts, [goal]])
        for i, c in enumerate(clutter):
            assert np.hypot(*(keep_free - c[:2]).T).min() > 1.3 - 3e-3
            others = np.delete(clutter, i, axis=0)
            if len(others):
                assert (np.hypot(*(others[:, :2] - c[:2]).T) - others[:, 2] - c[2]).min() >= 0.72 - 6e-3
    # some crowd visitors are distracted (they notice the robot at 0.7 m and walk slowly), some stand
    assert notices and all(n == 0.7 and 0.4 <= s <= 0.7 for n, s in notices)
    assert crowd_standers > 0


def test_generated_zone_choice_people_scale_and_time_limits():
    from dbnlab.errors import ParameterError

    doc = generate_map(rng=np.random.default_rng(1), zones=("corridor", "room"), people_scale=0.0)
    assert [z["type"] for z in doc["zones"]] == ["corridor", "room", "door"]
    assert doc["people"] == []
    assert generate_map(rng=np.random.default_rng(2), zones=("room",))["time_limit_s"] == 90.0  # a short mission
    assert generate_map(rng=np.random.default_rng(3), zones=("corridor",) * 8)["time_limit_s"] == 300.0  # a long one
    with pytest.raises(ParameterError, match=r"zone type 'lake' unknown; known: \['room', 'corridor', 'clutter', 'crowd'\]"):
        generate_map(rng=np.random.default_rng(0), zones=("room", "lake"))
    with pytest.raises(MapError, match=r"generated map 'x': no valid layout in 0 tries"):
        generate_map(rng=np.random.default_rng(0), name="x", max_tries=0)


def test_generate_map_set_writes_indented_maps_from_spawned_seeds(tmp_path):
    from dbnlab.navigation.generator import generate_map_set

    paths = generate_map_set(tmp_path / "set", 2, seed=5, prefix="m")
    assert [p.name for p in paths] == ["m-00.json", "m-01.json"]
    assert sorted(p.name for p in (tmp_path / "set").iterdir()) == ["m-00.json", "m-01.json"]
    for i, ss in enumerate(np.random.SeedSequence(5).spawn(2)):
        doc = generate_map(rng=np.random.default_rng(ss), name=f"m-{i:02d}")
        assert paths[i].read_text(encoding="utf-8") == json.dumps(doc, indent=1) + "\n"


def test_a_map_folder_lists_json_files_in_any_case_and_leaves_hidden_files_out(tmp_path):
    """A macOS copy leaves ``._name.json`` beside every file (binary, not a map): it is not a
    map of the folder, nor is any other hidden file; ``Office.JSON`` is."""
    from dbnlab.navigation.world import map_files

    (tmp_path / "a.json").write_text(json.dumps(_doc(name="a")))
    (tmp_path / "Office.JSON").write_text(json.dumps(_doc(name="office")))
    (tmp_path / "._a.json").write_bytes(b"\x00\x05\x16\x07\x00\x02\x00\x00Mac OS X        ")
    (tmp_path / ".draft.json").write_text("{")
    (tmp_path / "notes.txt").write_text("not a map")
    (tmp_path / "sub.json").mkdir()
    assert [p.name for p in map_files(tmp_path)] == ["Office.JSON", "a.json"]
    assert [w.name for w in load_maps(tmp_path)] == ["office", "a"]
    (tmp_path / "a.json").unlink()
    (tmp_path / "Office.JSON").unlink()
    with pytest.raises(MapError, match=r"no \*\.json map files"):
        map_files(tmp_path)


OTHER_MAPS = sorted((Path(__file__).resolve().parents[2] / "data" / "maps" / "other").glob("*.json"))


@pytest.mark.parametrize("path", OTHER_MAPS, ids=[p.stem for p in OTHER_MAPS])
def test_maps_of_other_kinds_load_and_run(path):
    """``data/maps/other``: maps unlike the generator's (a 60 x 40 m office, the same in UTM
    coordinates and drawn as 1,539 wall pieces with 64 people, a 1.2 m maze, a 50-person hall,
    walls at 30 degrees, 278 obstacles and no walls, doors of 0.8 to 0.9 m, ...) stay valid
    maps, and a hand-tuned navigation starts on each."""
    from dbnlab.navigation import StaticSchedule, simulate_run
    from dbnlab.navigation.params import HAND_TUNED

    world = load_map(path)
    assert world.name == path.stem
    assert np.isfinite(world.planner.distance_to_goal(world.start[:2]))
    log, summary = simulate_run(world, StaticSchedule(HAND_TUNED), rng=np.random.default_rng(0), max_time_s=2.0)
    assert len(log) >= 5 and summary["duration_s"] <= 2.4
