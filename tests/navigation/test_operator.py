"""The operator's judgement rule by rule, at the thresholds of :data:`OPERATOR`, and its label
delay against the clutter bias."""

from __future__ import annotations

import numpy as np
import pytest

from dbnlab.navigation.operator import OPERATOR, OperatorModel, judge, time_to_collision

# nobody around, nothing close, a short way ahead (neither shy rule applies), steady speed
CALM = dict(v=0.4, accel=0.0, person_dist=np.inf, v_towards_person=0.0, ttc=np.inf, front_clear=0.5,
            obstacle_dist=0.5, stopped_s=0.0, a_max=0.6)


def _j(**over):
    return judge(**dict(CALM, **over))


def test_calm_baseline_is_good():
    assert _j() == "good"


@pytest.mark.parametrize(
    ("d", "v_ok", "v_bad"),
    [(0.5, 0.3, 0.36), (0.825, 0.5, 0.6), (1.15, 0.74, 0.8)],
)
def test_personal_zone_speed_limit_grows_linearly_from_the_intimate_to_the_personal_boundary(d, v_ok, v_bad):
    th = OPERATOR
    limit = th.personal_v_near + (d - th.intimate_m) / (th.personal_m - th.intimate_m) * (th.personal_v_far - th.personal_v_near)
    assert v_ok < limit < v_bad
    assert _j(person_dist=d, v=v_ok) == "good"
    assert _j(person_dist=d, v=v_bad) == "aggressive"


def test_closing_in_on_a_person_within_approach_range_is_aggressive():
    assert _j(person_dist=1.8, v=0.6, v_towards_person=0.6) == "aggressive"
    assert _j(person_dist=1.8, v=0.6, v_towards_person=0.4) == "good"
    assert _j(person_dist=2.5, v=0.6, v_towards_person=0.6) == "good"  # beyond approach_range_m


@pytest.mark.parametrize("accel", [0.5, -0.5])
def test_hard_acceleration_or_braking_near_a_person_is_aggressive(accel):
    assert _j(person_dist=1.0, v=0.3, accel=accel) == "aggressive"  # |accel| > 0.6 * a_max
    assert _j(person_dist=1.0, v=0.3, accel=accel / 2) == "good"
    assert _j(person_dist=1.5, v=0.3, accel=accel) == "good"  # beyond accel_range_m


def test_brushing_an_obstacle_fast_is_aggressive():
    assert _j(obstacle_dist=0.1, v=0.7) == "aggressive"
    assert _j(obstacle_dist=0.1, v=0.5) == "good"
    assert _j(obstacle_dist=0.2, v=0.7) == "good"


def test_slow_is_shy_only_with_the_way_clear_and_nobody_in_the_personal_zone():
    assert _j(v=0.1, front_clear=3.0) == "shy"
    assert _j(v=0.1, front_clear=3.0, person_dist=1.0) == "good"  # slowing for someone is fine
    assert _j(v=0.1, front_clear=2.0) == "good"


def test_stopped_is_shy_only_with_the_way_ahead_clear():
    assert _j(v=0.0, stopped_s=2.0, front_clear=1.5, person_dist=1.0) == "shy"
    assert _j(v=0.0, stopped_s=3.0, front_clear=0.8, person_dist=1.0) == "good"  # blocked: waiting is fine
    assert _j(v=0.0, stopped_s=1.6, front_clear=1.5, person_dist=1.0) == "good"  # not long enough


def test_time_to_collision_is_infinite_when_moving_apart():
    t = time_to_collision(np.array([[2.0, 0.0]]), np.array([[1.0, 0.0]]), np.array([0.5]))
    assert np.isinf(t).all()


def test_clutter_bias_never_hides_an_aggressive_judgement():
    op = OperatorModel(0.4, rng=np.random.default_rng(0), th=type(OPERATOR)(label_noise=0.0))
    for _ in range(10):
        op.label("aggressive", accel=0.0, obstacle_dist=0.3)  # in clutter for the whole window
    assert op.label("aggressive", accel=0.5, obstacle_dist=0.3) == "aggressive"
    assert op.label("shy", accel=0.5, obstacle_dist=0.3) == "good"  # the bias, without the delay


def test_labels_are_replaced_at_about_the_noise_rate():
    op = OperatorModel(0.4, rng=np.random.default_rng(0), th=type(OPERATOR)(label_noise=0.2))
    out = [op.label("good", accel=0.0, obstacle_dist=3.0) for _ in range(2000)]
    assert 0.15 < np.mean(np.array(out) != "good") < 0.25
    assert {"aggressive", "shy"} <= set(out)
