"""People's motion in a bare room, the robot parked far away unless a test puts it in the way."""

from __future__ import annotations

import numpy as np

from dbnlab.navigation import parse_map
from dbnlab.navigation.people import MAX_SPEED_FACTOR, WAYPOINT_REACHED_M, Crowd

FAR = np.array([0.5, 0.5])


def _crowd(corridor_doc, person, seed=0):
    world = parse_map(corridor_doc(obstacles=[], people=[dict({"radius": 0.25, "attentive": True}, **person)]))
    return Crowd.from_world(world, rng=np.random.default_rng(seed)), world


def _walk(crowd, world, seconds, robot=FAR, seed=1):
    rng = np.random.default_rng(seed)
    track = []
    for _ in range(round(seconds / 0.1)):
        crowd.update(0.1, world.segments, world.circles, robot, np.zeros(2), 0.27, rng=rng)
        track.append((crowd.pos[0].copy(), np.hypot(*crowd.vel[0])))
    return np.array([p for p, _ in track]), np.array([s for _, s in track])


def test_a_walker_that_does_not_loop_turns_back_at_its_last_waypoint(corridor_doc):
    crowd, world = _crowd(corridor_doc, {"waypoints": [[2.0, 1.5], [6.0, 1.5]], "speed": 1.0, "loop": False})
    pos, _ = _walk(crowd, world, 9.0)
    assert pos[:, 0].max() > 6.0 - WAYPOINT_REACHED_M - 0.05  # got to the far end
    assert pos[-1, 0] < 3.0  # and came back


def test_a_walker_pauses_at_a_waypoint_then_walks_on(corridor_doc):
    crowd, world = _crowd(corridor_doc, {"waypoints": [[2.0, 1.5], [4.0, 1.5]], "speed": 1.0, "pause_s": 3.0, "loop": False})
    pos, speed = _walk(crowd, world, 10.0)
    arrive = int(np.argmax(pos[:, 0] > 4.0 - WAYPOINT_REACHED_M))
    assert speed[arrive + 10 : arrive + 25].max() < 0.1  # 1 to 2.5 s into the pause: stands
    assert pos[-1, 0] < 3.0  # then walks back


def test_a_person_with_speed_0_stands_at_its_first_waypoint_and_returns_when_pushed(corridor_doc):
    # two waypoints but speed 0: stands, as one with a single waypoint does (the map's
    # validation treats both alike), instead of drifting with the jitter
    for person in ({"waypoints": [[3.0, 1.5], [6.0, 1.5]], "speed": 0}, {"waypoints": [[3.0, 1.5]], "speed": 0}):
        crowd, world = _crowd(corridor_doc, person)
        pos, _ = _walk(crowd, world, 60.0)
        assert np.hypot(*(pos - [3.0, 1.5]).T).max() < 0.15
        crowd.pos[0] = [3.6, 1.5]  # pushed away from its place
        pos, _ = _walk(crowd, world, 10.0)
        assert np.hypot(*(pos[-1] - [3.0, 1.5])) < 0.15


def test_walkers_never_exceed_their_speed_cap_even_when_pushed(corridor_doc):
    crowd, world = _crowd(corridor_doc, {"waypoints": [[4.0, 1.5], [6.0, 1.5]], "speed": 0.5})
    cap = max(crowd.speed[0] * MAX_SPEED_FACTOR, 0.3)
    _, speed = _walk(crowd, world, 3.0, robot=np.array([4.3, 1.5]))  # the robot right in front
    assert speed.max() <= cap + 1e-9
    assert speed.max() > 0.9 * cap  # the push does drive it to the cap


def test_an_attentive_walker_meeting_the_robot_steps_to_its_own_right(corridor_doc):
    # walking towards -x, one's right is +y
    for seed in range(3):
        crowd, world = _crowd(corridor_doc, {"waypoints": [[7.0, 1.5], [1.0, 1.5]], "speed": 1.0, "loop": False}, seed)
        pos, _ = _walk(crowd, world, 4.0, robot=np.array([3.5, 1.5]), seed=seed)
        assert pos[-1, 1] > 1.5 + 0.4 and pos[:, 1].min() > 1.5 - 0.1  # sidesteps to +y, never to -y


def _every_pair_wall_forces(pos, radius, segments):
    """The wall forces on every (person, segment) pair, as the crowd computes them on small
    maps."""
    from dbnlab.navigation import people
    from dbnlab.navigation.world import point_segment_distance

    d, cp = point_segment_distance(pos, segments)
    diff = pos[:, None, :] - cp
    mag = people.A_WALL * np.exp((radius[:, None] - d) / people.B_WALL)
    mag = np.where(d < people.WALL_REACH_M, mag, 0.0)
    return (mag[..., None] * diff / np.maximum(d, 1e-6)[..., None]).sum(axis=1)


def test_wall_forces_from_the_near_pairs_are_those_of_every_pair():
    """Large maps: the wall forces computed on the pairs within reach equal those of every
    pair (random people, long walls and short edges, people on and beside the walls)."""
    from dbnlab.navigation.people import wall_forces_near

    rng = np.random.default_rng(1)
    for trial in range(40):
        n_people, n_seg = int(rng.integers(1, 64)), int(rng.integers(1, 600))
        pos = rng.uniform(0, 30, (n_people, 2))
        radius = rng.uniform(0.2, 0.3, n_people)
        seg = rng.uniform(0, 30, (n_seg, 4))
        if trial % 2:
            seg[:, 2:] = seg[:, :2] + rng.uniform(-2, 2, (n_seg, 2))
        seg[0, :2] = pos[0] + 0.1  # one person beside a wall's end
        ref = _every_pair_wall_forces(pos, radius, seg)
        assert np.abs(ref).max() > 0
        np.testing.assert_allclose(wall_forces_near(pos, radius, seg), ref, rtol=1e-12,
                                   atol=1e-12, err_msg=f"scene {trial}")


def test_the_segment_grid_finds_the_near_pairs_of_every_pair_in_their_order():
    """Large maps: a person's cell of the segment grid lists every segment within reach, so the
    near pairs and their order, hence the forces to the last bit, are those found among all
    pairs -- people inside, at the reach of a box and far outside the grid, short and long
    walls, small and 200 m scenes. A grid past its entry limit is not built."""
    from dbnlab.navigation.people import WALL_REACH_M, SegmentGrid, wall_forces_near
    from dbnlab.navigation.world import segment_box_gap_sq

    rng = np.random.default_rng(5)
    for trial in range(120):
        n_people, n_seg = int(rng.integers(1, 64)), int(rng.integers(1, 600))
        size = float((5.0, 30.0, 200.0)[trial % 3])
        seg = rng.uniform(-size / 2, size, (n_seg, 4))
        if trial % 2:
            seg[:, 2:] = seg[:, :2] + rng.uniform(-3, 3, (n_seg, 2))
        pos = rng.uniform(-size, 1.5 * size, (n_people, 2))
        pos[0] = [min(seg[0, 0], seg[0, 2]) - WALL_REACH_M, seg[0, 1]]  # at the reach: out
        if n_people > 1:
            pos[1] = [min(seg[0, 0], seg[0, 2]) - np.nextafter(WALL_REACH_M, 0), seg[0, 1]]  # just in
        grid = SegmentGrid.build(seg)
        pi, si = np.nonzero(segment_box_gap_sq(pos, seg) < WALL_REACH_M * WALL_REACH_M)
        gi, gs = grid.near_pairs(pos)
        np.testing.assert_array_equal(gi, pi, err_msg=f"scene {trial}")
        np.testing.assert_array_equal(gs, si, err_msg=f"scene {trial}")
        radius = rng.uniform(0.2, 0.3, n_people)
        assert np.array_equal(wall_forces_near(pos, radius, seg, grid), wall_forces_near(pos, radius, seg))
    assert SegmentGrid.build(seg, max_entries=10) is None
    assert SegmentGrid.build(np.zeros((0, 4))) is None


def test_circle_forces_are_those_of_the_small_map_arithmetic():
    """Large maps: the circles' forces summed component by component equal the crowd's
    small-map arithmetic (random people and circles, a person touching a circle, one next to
    a circle's centre)."""
    from dbnlab.navigation import people

    rng = np.random.default_rng(2)
    for trial in range(40):
        n_people, n_circ = int(rng.integers(1, 64)), int(rng.integers(1, 600))
        pos = rng.uniform(0, 30, (n_people, 2))
        radius = rng.uniform(0.2, 0.3, n_people)
        circ = np.column_stack([rng.uniform(0, 30, (n_circ, 2)), rng.uniform(0.1, 1.0, n_circ)])
        circ[0, :2] = pos[0] + [circ[0, 2] + radius[0], 0.0]  # touching
        if n_people > 1:
            circ[-1, :2] = pos[1] + [1e-4, 0.0]  # next to a centre: the direction still counts
        diff = pos[:, None, :] - circ[None, :, :2]
        dc = np.linalg.norm(diff, axis=-1)
        mag = people.A_WALL * np.exp((radius[:, None] - (dc - circ[None, :, 2])) / people.B_WALL)
        ref = (mag[..., None] * diff / np.maximum(dc, 1e-6)[..., None]).sum(axis=1)
        assert np.abs(ref).max() > 0
        np.testing.assert_allclose(people.circle_forces(pos, radius, circ), ref, rtol=1e-12,
                                   atol=1e-12 * np.abs(ref).max(), err_msg=f"scene {trial}")


def test_a_crowd_walks_the_same_with_and_without_the_near_pairs(corridor_doc, monkeypatch):
    """The crowd's update takes the large-map paths beyond PAIRS_NEAR_MIN pairs (the walls'
    near pairs, the circles' component sums): the people of a corridor with an obstacle walk
    the same way through both."""
    from dbnlab.navigation import people

    walkers = [{"waypoints": [[3.0, 0.4 + 0.3 * i], [7.0, 2.6 - 0.3 * i]], "speed": 1.0,
                "radius": 0.25, "loop": True} for i in range(4)]
    world = parse_map(corridor_doc(people=walkers))
    paths = []
    for threshold in (10**9, 0, 0):
        monkeypatch.setattr(people, "PAIRS_NEAR_MIN", threshold)
        crowd = Crowd.from_world(world, rng=np.random.default_rng(3))
        assert (crowd.grid is not None) == (threshold == 0)
        if len(paths) == 2:
            crowd.grid = None  # the near pairs among all pairs
        rng = np.random.default_rng(4)
        for _ in range(100):
            crowd.update(0.1, world.segments, world.circles, FAR, np.zeros(2), 0.3, rng=rng)
        paths.append(crowd.pos.copy())
    assert len(world.people) and len(world.segments) and len(world.circles)
    np.testing.assert_allclose(paths[1], paths[0], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(paths[1], paths[2])
