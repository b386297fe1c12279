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
