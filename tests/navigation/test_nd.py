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
