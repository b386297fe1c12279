"""ND picks each situation in constructed scenes (robot at the origin facing +x)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dbnlab.navigation.laser import LaserSpec, cast_rays
from dbnlab.navigation.nd import NDState, nd_step

LASER = LaserSpec()
PARAMS = {"size_growing": 0.06, "security_distance": 0.35, "max_v": 0.45, "max_w": 0.9, "linearity": 1.0}


def _nd(segments=(), circles=(), goal=(3.0, 0.0), params=PARAMS):
    segs = np.asarray(segments, float).reshape(-1, 4)
    circ = np.asarray(circles, float).reshape(-1, 3)
    r = cast_rays(np.zeros(2), LASER.angles, segs, circ, LASER.range_max)
    return nd_step(r, LASER.angles, LASER.range_max, np.asarray(goal, float), params, NDState(), 0.0)


def _box(x0, y0, x1, y1):
    return [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]]


def test_hsgr_goal_in_free_sight():
    out = _nd(segments=_box(-5, -5, 8, 5))
    assert out.situation == "HSGR"
    assert abs(out.direction) < 1e-9 and out.v == pytest.approx(0.45)


def test_hsnr_narrow_door_goal_beyond_and_aside():
    # wall at x = 2 with a 1.0 m door at y in [-0.5, 0.5]; the goal lies behind the wall
    walls = [[2, -5, 2, -0.5], [2, 0.5, 2, 5], [-5, -5, 8, -5], [-5, 5, 8, 5], [8, -5, 8, 5]]
    out = _nd(segments=walls, goal=(4.0, 1.5))
    assert out.situation == "HSNR"
    assert abs(out.direction) < math.radians(8)  # through the middle of the door
    assert out.n_valleys >= 1


def test_hswr_wide_region_beside_a_wall():
    # a wall ahead blocks the goal; the space to its left is wide open
    walls = [[2, -4, 2, 0.5], [-5, -5, 8, -5], [-5, 5, 8, 5], [8, -5, 8, 5]]
    out = _nd(segments=walls, goal=(4.0, 0.0))
    assert out.situation == "HSWR"
    edge = math.atan2(0.5, 2.0)
    assert out.direction > edge  # passes the wall's end on the free side, with clearance


def test_ls1_obstacle_close_on_one_side_deflects_away():
    out = _nd(segments=_box(-5, -5, 8, 5), circles=[[0.3, -0.45, 0.1]])
    assert out.situation == "LS1"
    assert out.direction > 0.05  # away from the obstacle on the right
    assert out.v < 0.45


def test_ls2_narrow_corridor_keeps_the_middle():
    walls = [[-3, -0.48, 6, -0.48], [-3, 0.52, 6, 0.52]]
    out = _nd(segments=walls)
    assert out.situation == "LS2"
    assert 0 < out.direction < math.radians(20)  # towards the side with more room


def test_stop_when_enclosed():
    out = _nd(segments=_box(-0.5, -0.5, 0.5, 0.5))
    assert out.situation == "STOP" and out.v == 0.0 and out.n_valleys == 0


def test_size_growing_closes_a_door():
    walls = [[2, -5, 2, -0.45], [2, 0.45, 2, 5], [-5, -5, 8, -5], [-5, 5, 8, 5], [8, -5, 8, 5]]
    small = _nd(segments=walls, goal=(4.0, 0.0), params=dict(PARAMS, size_growing=0.0))
    big = _nd(segments=walls, goal=(4.0, 0.0), params=dict(PARAMS, size_growing=0.25))
    assert small.situation in ("HSGR", "HSNR") and small.v > 0.2
    assert big.situation == "STOP"


def test_ls1_sign_is_stable_for_an_obstacle_dead_ahead():
    state = NDState()
    segs = np.asarray(_box(-5, -5, 8, 5), float)
    dirs = []
    rng = np.random.default_rng(0)
    for _ in range(20):
        circ = np.array([[0.55, rng.normal(0, 0.01), 0.1]])
        r = cast_rays(np.zeros(2), LASER.angles, segs, circ, LASER.range_max)
        dirs.append(nd_step(r, LASER.angles, LASER.range_max, np.array([3.0, 0.0]), PARAMS, state, 0.0).direction)
    assert len({np.sign(d) for d in dirs}) == 1


@pytest.mark.parametrize("goal", [(0.0, 3.0), (0.0, -3.0), (-3.0, 0.1)])
def test_angular_speed_never_exceeds_max_w_free_or_stopped(goal):
    for segs in (_box(-5, -5, 8, 5), _box(-0.5, -0.5, 0.5, 0.5)):  # open (HSGR), enclosed (STOP)
        for max_w in (0.3, 0.9):
            out = _nd(segments=segs, goal=goal, params=dict(PARAMS, max_w=max_w))
            assert out.w == pytest.approx(math.copysign(max_w, out.direction))  # saturated towards the goal
            assert abs(out.v) <= 1e-9  # a goal at 90° or behind: turn in place


def test_linear_speed_is_max_v_times_cos_of_the_heading_error_to_the_linearity_power():
    goal = (3 * math.cos(0.7), 3 * math.sin(0.7))  # in free sight, 0.7 rad to the left
    for k in (0.5, 1.0, 3.0):
        for max_v in (0.15, 0.9):
            out = _nd(segments=_box(-5, -5, 8, 5), goal=goal, params=dict(PARAMS, linearity=k, max_v=max_v))
            assert out.situation == "HSGR" and out.direction == pytest.approx(0.7)
            assert out.v == pytest.approx(max_v * math.cos(0.7) ** k)


def test_the_security_distance_decides_whether_a_near_obstacle_means_low_safety():
    # the obstacle's surface is 0.44 m from the centre, 0.11 m from the grown body (R = 0.33 m)
    circle = [[0.3, -0.45, 0.1]]
    small = _nd(segments=_box(-5, -5, 8, 5), circles=circle, params=dict(PARAMS, security_distance=0.1))
    big = _nd(segments=_box(-5, -5, 8, 5), circles=circle, params=dict(PARAMS, security_distance=0.2))
    assert small.situation == "HSGR" and small.v == pytest.approx(0.45)
    assert big.situation == "LS1"


@pytest.mark.parametrize("ds", [0.2, 0.35, 0.8])
def test_low_safety_speed_is_bounded_by_the_nearest_front_return_over_the_security_distance(ds):
    params = dict(PARAMS, security_distance=ds)
    circle = [[0.3, -0.45, 0.1]]
    out = _nd(segments=_box(-5, -5, 8, 5), circles=circle, params=params)
    assert out.situation == "LS1"
    r = cast_rays(np.zeros(2), LASER.angles, np.asarray(_box(-5, -5, 8, 5), float), np.asarray(circle), LASER.range_max)
    front = r[np.abs(LASER.angles) < math.radians(60)].min()  # the obstacle's surface, 0.44 m
    c_front = min(max((front - 0.27) / ds, 0.15), 1.0)
    assert 0 < out.v <= params["max_v"] * c_front + 1e-9


@pytest.mark.parametrize("ds", [0.35, 0.8])
def test_hswr_passes_the_wall_end_at_the_grown_radius_plus_security_distance(ds):
    walls = [[2, -4, 2, 0.5], [-5, -5, 8, -5], [-5, 5, 8, 5], [8, -5, 8, 5]]
    out = _nd(segments=walls, goal=(4.0, 0.0), params=dict(PARAMS, security_distance=ds))
    assert out.situation == "HSWR"
    R = 0.27 + PARAMS["size_growing"]
    end = math.hypot(2.0, 0.5)
    expected = math.atan2(0.5, 2.0) + math.atan2(R + ds, end)  # tangent-like offset past the end
    assert abs(out.direction - expected) < math.radians(2) + 0.01  # the region edge is a 2° sector's border


def test_a_goal_behind_in_unseen_space_is_not_in_free_sight():
    # the laser sees only the front half; unknown space is no passage: turn towards the goal, in place
    out = _nd(segments=_box(-5, -5, 8, 5), goal=(-3.0, 0.5))
    assert out.situation != "HSGR"
    assert out.v == 0.0 and out.w == pytest.approx(PARAMS["max_w"])
