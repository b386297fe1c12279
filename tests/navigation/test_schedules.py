"""Parameter schedules by name."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dbnlab.errors import ParameterError
from dbnlab.navigation.params import PARAMETER_NAMES, all_combinations
from dbnlab.navigation.schedules import RandomSchedule, StaticSchedule, schedule_factory


def test_random_static_holds_one_uniform_combination_per_run():
    factory = schedule_factory("random-static")
    assert factory.name == "random-static"
    rng = np.random.default_rng(0)
    combos = {tuple(map(float, c)) for c in all_combinations()}
    seen = []
    for _ in range(200):
        sch = factory(None, rng)
        assert isinstance(sch, StaticSchedule)
        first = sch(pd.DataFrame(), 0.0)
        # the same set at every call of the run
        assert sch(pd.DataFrame(), 57.0) == first
        seen.append(tuple(first[n] for n in PARAMETER_NAMES))
    assert set(seen) <= combos
    # uniform over 576 combinations: 200 draws hit many different ones and every top speed
    assert len(set(seen)) > 150
    assert {s[PARAMETER_NAMES.index("max_v")] for s in seen} == {0.3, 0.55, 0.9, 1.2}


def test_unknown_schedule_names_list_the_known_ones():
    with pytest.raises(ParameterError, match="random-static"):
        schedule_factory("static-random")


def _changes(schedule, times):
    """The times at which the schedule's answer changed object, and the answers."""
    out, last, empty = [], None, pd.DataFrame()
    for t in times:
        p = schedule(empty, float(t))
        if p is not last:
            out.append((float(t), p))
            last = p
    return out


def test_random_schedule_holds_each_draw_two_to_ten_seconds():
    step = 0.1
    times = np.arange(0.0, 400.0, step)
    holds = []
    for seed in range(20):
        changes = _changes(RandomSchedule(rng=np.random.default_rng(seed)), times)
        assert changes[0][0] == 0.0  # a draw at the first call
        starts = [t for t, _ in changes]
        holds += list(np.diff(starts))
        assert starts[1] >= 2.0 - 1e-9  # the first hold too
    holds = np.array(holds)
    assert holds.min() >= 2.0 - 1e-9 and holds.max() <= 10.0 + step + 1e-9
    # U(2, 10): mean 6, and holds near both ends
    assert abs(holds.mean() - 6.0) < 0.15
    assert holds.min() < 2.2 and holds.max() > 9.8


class _EdgeRng:
    """Answers every draw with its upper end (integers: the last index), and records the draws."""

    def __init__(self):
        self.calls = []

    def integers(self, n):
        self.calls.append(("integers", n))
        return n - 1

    def uniform(self, lo, hi):
        self.calls.append(("uniform", lo, hi))
        return hi


def test_random_schedules_draw_among_all_combinations_up_to_the_last():
    last = dict(zip(PARAMETER_NAMES, map(float, all_combinations()[-1])))
    rng = _EdgeRng()
    sch = RandomSchedule(rng=rng)
    empty = pd.DataFrame()
    assert sch(empty, 0.0) == last
    assert rng.calls == [("integers", len(all_combinations())), ("uniform", 2.0, 10.0)]
    sch(empty, 9.9)
    assert len(rng.calls) == 2  # held until 10 s
    sch(empty, 10.0)
    assert len(rng.calls) == 4
    rng = _EdgeRng()
    assert schedule_factory("random-static")(None, rng)(empty, 0.0) == last
    assert rng.calls == [("integers", len(all_combinations()))]


def _oracle_world(corridor_doc):
    from dbnlab.navigation.world import parse_map

    doc = corridor_doc(zones=[{"type": "room", "box": [0, 0, 4, 3]}, {"type": "door", "box": [4, 0, 4.5, 3]},
                              {"type": "corridor", "box": [4.5, 0, 7, 3]}], obstacles=[])
    return parse_map(doc)


def _set(max_v):
    return {"size_growing": 0.0, "security_distance": 0.35, "max_v": max_v, "max_w": 0.9, "linearity": 1.0}


TABLE = {"room": _set(0.9), "door": _set(0.3), "corridor": _set(0.55), "": _set(1.2)}


def _pose(*rows):
    return pd.DataFrame([{"truth_x": x, "truth_y": y, "truth_theta": th} for x, y, th in rows])


@pytest.mark.parametrize("rows, max_v", [
    ((), 0.9),  # no row yet: the map's start, in the room, the room ahead
    (((3.5, 1.5, 0.0),), 0.3),  # the door 0.7 m ahead is slower
    (((3.5, 1.5, np.pi),), 0.9),  # heading back into the room
    (((3.5, 1.5, np.pi / 2),), 0.9),  # heading along the door, still in the room ahead
    (((4.2, 1.5, np.pi),), 0.3),  # in the door, the room ahead: the slower is the door
    (((5.0, 1.5, np.pi),), 0.3),  # in the corridor, the door ahead
    (((5.5, 1.5, 0.0),), 0.55),
    (((6.5, 1.5, 0.0),), 0.55),  # past the corridor's end ahead: unannotated is faster
    (((7.5, 1.5, np.pi),), 0.55),  # unannotated here, the corridor ahead
    (((7.5, 1.5, 0.0),), 1.2),
    (((3.5, 1.5, 0.0), (6.5, 1.5, 0.0)), 0.55),  # the last row is the pose
])
def test_zone_oracle_takes_the_slower_of_here_and_lookahead(corridor_doc, rows, max_v):
    from dbnlab.navigation.schedules import LOOKAHEAD_M, ZoneOracle

    world = _oracle_world(corridor_doc)
    oracle = ZoneOracle(world, table=TABLE)
    assert oracle.lookahead == LOOKAHEAD_M == 0.7
    assert oracle(_pose(*rows), 1.0)["max_v"] == max_v


def test_zone_oracle_falls_back_to_the_unannotated_set_then_hand_tuned(corridor_doc):
    from dbnlab.navigation.params import HAND_TUNED
    from dbnlab.navigation.schedules import ORACLE_TABLE, ZoneOracle

    world = _oracle_world(corridor_doc)
    no_corridor = {k: v for k, v in TABLE.items() if k != "corridor"}
    assert ZoneOracle(world, table=no_corridor)(_pose((6.0, 1.5, 0.0)), 0.0)["max_v"] == 1.2
    bare = {"room": _set(0.9)}
    assert ZoneOracle(world, table=bare)(_pose((7.5, 1.5, 0.0)), 0.0) == HAND_TUNED
    default = ZoneOracle(world)
    assert default(_pose((3.0, 1.5, np.pi)), 0.0) == ORACLE_TABLE["room"]
    assert default(_pose((4.2, 1.5, 0.0)), 0.0) == ORACLE_TABLE["door"]
    assert default(_pose((7.5, 1.5, 0.0)), 0.0) == HAND_TUNED


def test_schedule_factory_names_and_parameter_sets():
    from dbnlab.navigation.params import HAND_TUNED
    from dbnlab.navigation.schedules import ZoneOracle, static_factory

    rng = np.random.default_rng(0)
    hand = schedule_factory("hand-tuned")
    assert hand.name == "hand-tuned"
    sch = hand(None, rng)
    assert sch.name == "hand-tuned" and sch(pd.DataFrame(), 0.0) == HAND_TUNED
    assert isinstance(schedule_factory("random")(None, rng), RandomSchedule)
    assert schedule_factory("random").name == "random"
    assert schedule_factory("oracle").name == "oracle"
    assert isinstance(schedule_factory("oracle")(None, rng), ZoneOracle)
    fixed = schedule_factory("static:0.08,0.35,0.9,0.5,1")
    assert fixed.name == "static:0.08,0.35,0.9,0.5,1"
    assert fixed(None, rng)(pd.DataFrame(), 3.0) == {"size_growing": 0.08, "security_distance": 0.35, "max_v": 0.9,
                                                     "max_w": 0.5, "linearity": 1.0}
    # values between levels snap to the nearest, and the label shows the snapped set
    named = schedule_factory("static:max_v=0.6,size_growing=0,security_distance=0.14,max_w=1.3,linearity=2.4")
    assert named.name == "static:0,0.15,0.55,1.4,2.5"
    assert named(None, rng)(pd.DataFrame(), 0.0) == HAND_TUNED
    near = static_factory({**HAND_TUNED, "max_v": 1.0})
    assert near.name == "static:0,0.15,0.9,1.4,2.5" and near.params["max_v"] == 0.9
    assert static_factory(HAND_TUNED, name="mine").name == "mine"


def test_zone_oracle_in_a_run_switches_by_the_zone_of_the_true_pose(corridor_doc):
    from dbnlab.navigation.schedules import ZoneOracle
    from dbnlab.navigation.sim import simulate_run

    world = _oracle_world(corridor_doc)
    log, summary = simulate_run(world, ZoneOracle(world, table=TABLE), rng=np.random.default_rng(0))
    assert summary["status"] == "end"
    x = log["truth_x"].to_numpy(float)
    v = log["max_v"].to_numpy(float)
    assert set(v[x < 2.5]) == {0.9}
    assert set(v[(x > 4.1) & (x < 4.4)]) == {0.3}
    assert set(v[x > 5.3]) == {0.55}


def test_oracle_table_is_the_one_the_report_describes():
    from dbnlab.navigation.params import HAND_TUNED
    from dbnlab.navigation.schedules import ORACLE_TABLE

    fast = {"size_growing": 0.0, "security_distance": 0.6, "max_v": 0.9, "linearity": 2.5}
    for zone in ("room", "corridor", "crowd"):
        assert {k: ORACLE_TABLE[zone][k] for k in fast} == fast, zone
    for zone in ("door", "clutter"):
        assert ORACLE_TABLE[zone]["max_v"] == 0.55, zone
    assert ORACLE_TABLE[""] == HAND_TUNED
    assert set(ORACLE_TABLE) == {"room", "corridor", "crowd", "door", "clutter", ""}


def test_parameter_levels_and_their_combinations():
    from dbnlab.navigation import params

    assert params.PARAMETERS == {
        "size_growing": (0.0, 0.08, 0.16, 0.25),
        "security_distance": (0.05, 0.15, 0.35, 0.6),
        "max_v": (0.3, 0.55, 0.9, 1.2),
        "max_w": (0.5, 0.9, 1.4),
        "linearity": (0.5, 1.0, 2.5),
    }
    assert params.ROBOT_RADIUS_M == 0.27
    assert params.N_COMBINATIONS == 4 * 4 * 4 * 3 * 3 == 576
    combos = all_combinations()
    assert combos.shape == (576, 5)
    # row i holds the levels of i written in the mixed radix (4, 4, 4, 3, 3), the last digit fastest
    for i in (0, 1, 2, 3, 9, 35, 575):
        digits, rest = [], i
        for n in (3, 3, 4, 4, 4):
            digits.insert(0, rest % n)
            rest //= n
        expected = {name: params.PARAMETERS[name][d] for name, d in zip(PARAMETER_NAMES, digits)}
        assert params.combination(i) == expected
        assert combos[i].tolist() == [expected[n] for n in PARAMETER_NAMES]
    assert params.combination(1) == {"size_growing": 0.0, "security_distance": 0.05, "max_v": 0.3, "max_w": 0.5, "linearity": 1.0}
    for bad in (-1, 576):
        with pytest.raises(ParameterError, match=rf"combination index {bad} outside 0..575"):
            params.combination(bad)


def test_snap_takes_the_nearest_level_and_refuses_unknown_missing_or_nan():
    from dbnlab.navigation.params import HAND_TUNED, snap

    assert snap({"size_growing": 0.11, "security_distance": 0.3, "max_v": 5.0, "max_w": -1.0, "linearity": 1.6}) == {
        "size_growing": 0.08, "security_distance": 0.35, "max_v": 1.2, "max_w": 0.5, "linearity": 1.0}
    with pytest.raises(ParameterError, match=r"here: unknown parameter\(s\) \['speed'\]"):
        snap({**HAND_TUNED, "speed": 1.0}, where="here")
    with pytest.raises(ParameterError, match=r"here: parameter 'max_w' missing"):
        snap({k: v for k, v in HAND_TUNED.items() if k != "max_w"}, where="here")
    with pytest.raises(ParameterError, match=r"schedule: parameter 'max_v' is nan"):
        snap({**HAND_TUNED, "max_v": float("nan")})


def test_parse_static_reads_values_in_order_or_by_name():
    from dbnlab.navigation.params import HAND_TUNED, parse_static

    assert parse_static("0, 0.15, 0.55, 1.4, 2.5,") == HAND_TUNED
    named = parse_static(" linearity = 2.4 ,max_w=1.4, max_v=0.6,security_distance=0.1, size_growing=0.25 ")
    assert named == {"size_growing": 0.25, "security_distance": 0.15, "max_v": 0.55, "max_w": 1.4, "linearity": 2.5}
    assert parse_static("size_growing=0.2500000001,security_distance=0.05,max_v=0.3,max_w=0.5,linearity=0.5")["size_growing"] == 0.25


@pytest.mark.parametrize(
    "text, match",
    [
        ("size_growing=-0.1,security_distance=0.15,max_v=0.55,max_w=1.4,linearity=2.5",
         r"^static schedule: size_growing=-0.1 outside its levels \[0, 0.25\]$"),
        ("size_growing=0.3,security_distance=0.15,max_v=0.55,max_w=1.4,linearity=2.5", r"size_growing=0.3 outside its levels"),
        ("0,0.15,0.55,1.4,3", r"^static schedule '0,0.15,0.55,1.4,3': linearity=3 outside its levels \[0.5, 2.5\]$"),
        ("0,0.15,0.55,1.4,2.5,1", r"expected 5 values \(size_growing, security_distance, max_v, max_w, linearity\), got 6"),
        ("0,0.15,0.55,1.4,linearity=2.5", r"values must be numbers"),
        ("size_growing=nan,security_distance=0.15,max_v=0.55,max_w=1.4,linearity=2.5", r"parameter 'size_growing' is nan"),
        ("size_growing=0,max_v=x", r"max_v='x' is not a number"),
    ],
)
def test_parse_static_refuses_values_off_the_levels_miscounted_or_not_numbers(text, match):
    from dbnlab.navigation.params import parse_static

    with pytest.raises(ParameterError, match=match):
        parse_static(text)
