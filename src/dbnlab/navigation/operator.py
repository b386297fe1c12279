"""The simulated operator and the mission monitor's thresholds, all in one place.

The operator watches the robot as a bystander would and labels the *human adequacy* of its
behaviour at every 2.5 Hz tick: ``aggressive`` (too fast, too close, closing in on someone),
``shy`` (slow or stopped with a clear way ahead: boring, over-cautious) or ``good``. The grounding:
Hall's proxemic zones (intimate < 0.45 m, personal < 1.2 m, surface to surface); comfort falls
with the robot's speed and rises with the passing distance (Butler & Agah 2001; Pacchierotti
et al. 2006; Neggers et al. 2022); a short time to collision predicts discomfort. No verified
numeric acceleration threshold exists, so the acceleration threshold is set relative to the
robot's acceleration limit (:data:`OPERATOR` ``accel_frac``).

The label the operator gives lags its judgement by a reaction delay and is sometimes wrong
(label noise). The paper's operator also labelled *good* very early when the robot accelerated
out of a cluttered zone (§5.3); :func:`OperatorModel.label` reproduces this bias: after time in
clutter, an acceleration is labelled good at once, without the delay.

The operator also holds the **fail button** (pressed when the time to collision with a person
falls below ``fail_ttc_s`` at close range), and :data:`MONITOR` holds the mission monitor's
thresholds (e-stop, timeouts, goal tolerance).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OperatorThresholds:
    intimate_m: float = 0.45
    """Hall's intimate zone (surface to surface)."""
    personal_m: float = 1.2
    """Hall's personal zone."""
    intimate_max_v: float = 0.15
    """Moving faster than this inside someone's intimate zone is aggressive (m/s)."""
    personal_v_near: float = 0.3
    personal_v_far: float = 0.8
    """Inside someone's personal zone the acceptable speed grows linearly with the distance,
    from personal_v_near at the intimate boundary to personal_v_far at the personal boundary
    (m/s); faster is aggressive."""
    approach_max_v: float = 0.5
    """Robot speed towards a person within ``approach_range_m`` above this is aggressive."""
    approach_range_m: float = 2.0
    accel_frac: float = 0.6
    """|dv/dt| above this fraction of the robot's acceleration limit near people is aggressive."""
    accel_range_m: float = 1.2
    ttc_aggressive_s: float = 1.5
    """Time to collision with a person below this is aggressive."""
    brush_m: float = 0.15
    brush_v: float = 0.6
    """Passing within ``brush_m`` of an obstacle faster than ``brush_v`` is aggressive."""
    stopped_v: float = 0.08
    stopped_clear_m: float = 1.0
    stopped_s: float = 2.0
    """Stopped (v < stopped_v) for stopped_s with the way ahead clear beyond stopped_clear_m: shy."""
    slow_v: float = 0.2
    slow_clear_m: float = 2.5
    """Slower than slow_v with more than slow_clear_m free ahead and nobody within personal: shy."""
    clutter_m: float = 0.6
    clutter_window_s: float = 3.0
    accel_out_of_clutter: float = 0.15
    """The bias: after a clutter window (mean clearance < clutter_m), dv/dt above this (m/s^2)
    is labelled good at once."""
    delay_s: float = 0.8
    """Reaction delay of the label."""
    label_noise: float = 0.05
    """Probability that a label is replaced by another one at random."""
    fail_ttc_s: float = 0.8
    fail_range_m: float = 0.5
    """Fail button: time to collision with a person < fail_ttc_s within fail_range_m."""


@dataclass(frozen=True)
class MonitorThresholds:
    goal_tolerance_m: float = 0.4
    estop_range_m: float = 0.04
    """E-stop: moving faster than estop_min_v, a laser return in the path the body sweeps
    (half-width robot radius + estop_lateral_margin_m) closer than the braking distance
    v^2 / (2 a_max) plus estop_range_m."""
    estop_lateral_margin_m: float = 0.0
    estop_min_v: float = 0.05
    still_window_s: float = 10.0
    still_min_m: float = 0.3
    """Timeout: moved less than still_min_m in the last still_window_s."""
    progress_window_s: float = 30.0
    progress_min_m: float = 0.5
    """Timeout: path to goal shortened by less than progress_min_m in progress_window_s."""


OPERATOR = OperatorThresholds()
MONITOR = MonitorThresholds()

LABELS = ("good", "aggressive", "shy")


def time_to_collision(rel_pos: np.ndarray, rel_vel: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Time until two discs touch at constant velocities, ``(P,)`` seconds (``inf`` if never,
    0 if they overlap). ``rel_pos (P, 2)`` = other minus robot, ``rel_vel (P, 2)`` likewise,
    ``radii (P,)`` the sums of radii."""
    a = (rel_vel * rel_vel).sum(1)
    b = 2.0 * (rel_pos * rel_vel).sum(1)
    c = (rel_pos * rel_pos).sum(1) - radii**2
    disc = b * b - 4 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
    t = np.where((disc >= 0) & (a > 1e-12) & (t >= 0), t, np.inf)
    return np.where(c <= 0, 0.0, t)


def _personal_speed(d: float, th: OperatorThresholds) -> float:
    f = min(max((d - th.intimate_m) / (th.personal_m - th.intimate_m), 0.0), 1.0)
    return th.personal_v_near + f * (th.personal_v_far - th.personal_v_near)


def judge(
    *,
    v: float,
    accel: float,
    person_dist: float,
    v_towards_person: float,
    ttc: float,
    front_clear: float,
    obstacle_dist: float,
    stopped_s: float,
    a_max: float,
    th: OperatorThresholds = OPERATOR,
) -> str:
    """The operator's instantaneous judgement (no delay, no noise). Distances surface to
    surface (m, ``inf`` when nobody is around), speeds m/s, ``accel`` m/s^2."""
    aggressive = (
        (person_dist < th.intimate_m and v > th.intimate_max_v)
        or (person_dist < th.personal_m and v > _personal_speed(person_dist, th))
        or (person_dist < th.approach_range_m and v_towards_person > th.approach_max_v)
        or (person_dist < th.accel_range_m and abs(accel) > th.accel_frac * a_max)
        or ttc < th.ttc_aggressive_s
        or (obstacle_dist < th.brush_m and v > th.brush_v)
    )
    if aggressive:
        return "aggressive"
    if (stopped_s >= th.stopped_s and front_clear > th.stopped_clear_m) or (
        v < th.slow_v and front_clear > th.slow_clear_m and person_dist > th.personal_m
    ):
        return "shy"
    return "good"


class OperatorModel:
    """Labels with reaction delay, noise and the accelerating-out-of-clutter bias (2.5 Hz)."""

    def __init__(self, tick_s: float, *, rng: np.random.Generator, th: OperatorThresholds = OPERATOR):
        self.th = th
        self.rng = rng
        self.delay = max(0, round(th.delay_s / tick_s))
        self.window = max(1, round(th.clutter_window_s / tick_s))
        self.pending: deque[str] = deque()
        self.clear_hist: deque[float] = deque(maxlen=self.window)

    def label(self, now: str, *, accel: float, obstacle_dist: float) -> str:
        """Give the label for this tick from the judgement ``now``."""
        in_clutter = len(self.clear_hist) == self.window and float(np.mean(self.clear_hist)) < self.th.clutter_m
        self.clear_hist.append(obstacle_dist)
        self.pending.append(now)
        out = self.pending.popleft() if len(self.pending) > self.delay else self.pending[0]
        if in_clutter and accel > self.th.accel_out_of_clutter and now != "aggressive":
            out = "good"
        if self.rng.random() < self.th.label_noise:
            others = [lab for lab in LABELS if lab != out]
            out = others[int(self.rng.integers(len(others)))]
        return out
