"""Nearness-diagram navigation (Minguez & Montano 2004), as run on the B21R.

One control step (:func:`nd_step`) takes the laser scan and the local goal in the robot frame
and returns the speed references, the situation and the number of valleys:

1. **Profile**: 360° in :data:`N_SECTORS` sectors of 2°, each the nearest return in it; sectors
   outside the laser's field of view hold a pseudo-obstacle just beyond the robot (unknown space
   is not a passage, so a blocked front gives STOP rather than an endless turn to the back).
2. **Gaps** between adjacent sectors whose distances differ by more than 2R,
   R = robot radius + size growing. **Regions** lie between consecutive gaps; a region is a
   valley when one of its gaps rises into it, and passable when it spans at least 180° or its
   opening (the distance between its two edge points) is at least 2R. ``n_valleys`` counts the
   passable ones.
3. **Choice** of the passable region nearest to the goal direction, with commitment: the region
   chosen at the previous step is kept unless another is better by more than
   :data:`SWITCH_MARGIN_RAD` (without this ND flip-flops between left and right while turning).
4. **Situation**: low safety when a return within the security distance lies within
   :data:`SECURITY_CONE_RAD` of the direction of motion (door jambs beside the robot do not
   count); LS1 with such returns on one side, LS2 on both; otherwise high safety: HSGR (goal in
   the region and in sight), HSWR (wide region: pass its edge at a clearance R + ds), HSNR
   (narrow region: aim at its middle). STOP when no passable region exists.
5. **Motion generator**: ω = clip(K_ω·err, ±max_w), v = max_v · c · cos(err)^k for |err| < 90°
   (else 0), k the linearity factor, c = min(1, clearance / ds) the security scaling in low
   safety.

The LS1 deflection keeps its sign for an obstacle almost dead ahead (within
:data:`DEAD_AHEAD_RAD`), so noise cannot make it swing from side to side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dbnlab.navigation.params import ROBOT_RADIUS_M

N_SECTORS = 180
SECTOR_RAD = 2 * math.pi / N_SECTORS
SECTOR_CENTRES = -math.pi + (np.arange(N_SECTORS) + 0.5) * SECTOR_RAD
WIDE_REGION_RAD = math.pi / 2
"""A region wider than this is "wide" (HSWR), else "narrow" (HSNR)."""
SWITCH_MARGIN_RAD = 0.6
SECURITY_CONE_RAD = math.radians(80)
DEAD_AHEAD_RAD = math.radians(15)
K_W = 2.0
"""Gain of the angular speed reference on the heading error (1/s)."""
PROFILE_MAX_M = 8.0
UNSEEN_MARGIN_M = 0.05

SITUATIONS = ("HSGR", "HSWR", "HSNR", "LS1", "LS2", "STOP")


def wrap(a):
    """Angle(s) wrapped to (-pi, pi]."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass
class NDState:
    """What ND remembers between control steps (world-frame direction of the chosen region and
    the side of the last LS1 deflection)."""

    region_dir_world: float | None = None
    ls1_side: float = 1.0


@dataclass(frozen=True)
class NDOutput:
    v: float
    w: float
    situation: str
    n_valleys: int
    direction: float  # robot frame, rad (the direction of motion chosen)


def profile(ranges: np.ndarray, angles: np.ndarray, range_max: float, size_growing: float) -> tuple[np.ndarray, np.ndarray]:
    """Sector profile ``(N_SECTORS,)`` and the mask of sectors seen by the laser.

    ``ranges (B,)`` metres, ``angles (B,)`` robot frame. Returns at ``range_max`` are "free"
    (distance ``PROFILE_MAX_M``); unseen sectors read ``R + UNSEEN_MARGIN_M``.
    """
    R = ROBOT_RADIUS_M + size_growing
    k = np.clip(((angles + math.pi) / SECTOR_RAD).astype(int), 0, N_SECTORS - 1)
    seen = np.zeros(N_SECTORS, dtype=bool)
    seen[k] = True
    d = np.full(N_SECTORS, PROFILE_MAX_M)
    r = np.where(ranges >= range_max - 1e-3, PROFILE_MAX_M, ranges)
    np.minimum.at(d, k, r)
    d[~seen] = R + UNSEEN_MARGIN_M
    return d, seen


def _in_span(a: float, a0: float, span: float) -> bool:
    return (a - a0) % (2 * math.pi) <= span


def nd_step(
    ranges: np.ndarray,
    angles: np.ndarray,
    range_max: float,
    goal: np.ndarray,
    params: dict[str, float],
    state: NDState,
    heading: float,
) -> NDOutput:
    """One ND control step.

    ``ranges (B,)``, ``angles (B,)`` robot frame; ``goal (2,)`` the local goal in the robot
    frame; ``params`` the five parameters; ``state`` updated in place; ``heading`` the robot's
    world heading (to keep the chosen region across steps).
    """
    sg = params["size_growing"]
    ds = params["security_distance"]
    R = ROBOT_RADIUS_M + sg
    d, seen = profile(ranges, angles, range_max, sg)
    theta_g = math.atan2(goal[1], goal[0])
    dist_g = math.hypot(goal[0], goal[1])

    # --- gaps and regions
    jump = np.abs(d - np.roll(d, -1)) > 2 * R  # gap between sector k and k+1
    gaps = np.flatnonzero(jump)
    regions = []  # (a0, span, e0, e1, passable, s_first, s_last)
    if len(gaps) == 0:
        if d.min() > R:
            regions.append((-math.pi, 2 * math.pi, np.inf, np.inf, True, 0, N_SECTORS - 1))
    else:
        ng = len(gaps)
        for j in range(ng):
            g0 = int(gaps[j])
            g1 = int(gaps[(j + 1) % ng])
            s_first = (g0 + 1) % N_SECTORS
            s_last = g1
            a0 = SECTOR_CENTRES[g0] + SECTOR_RAD / 2
            n_sec = (s_last - s_first) % N_SECTORS + 1
            span = n_sec * SECTOR_RAD
            d_in0, d_out0 = d[s_first], d[g0]
            d_in1, d_out1 = d[s_last], d[(g1 + 1) % N_SECTORS]
            rising0 = d_in0 > d_out0
            rising1 = d_in1 > d_out1
            if not (rising0 or rising1):
                continue
            e0 = min(d_in0, d_out0)
            e1 = min(d_in1, d_out1)
            a1 = a0 + span
            if span >= math.pi:
                passable = True
            else:
                w = math.hypot(e0 * math.cos(a0) - e1 * math.cos(a1), e0 * math.sin(a0) - e1 * math.sin(a1))
                passable = w >= 2 * R
            if passable:
                # the robot must fit at the region's own depth as well
                passable = (
                    float(d[s_first] if n_sec == 1 else _region_max(d, s_first, n_sec)) > R + 0.05
                )
            regions.append((a0, span, e0, e1, passable, s_first, n_sec))
    passable = [r for r in regions if r[4]]
    n_valleys = len(passable)

    if not passable:
        state.region_dir_world = None
        return NDOutput(0.0, 0.0, "STOP", 0, 0.0)

    # --- choose the region nearest to the goal direction, with commitment
    def cost(r) -> float:
        a0, span = r[0], r[1]
        if _in_span(theta_g, a0, span):
            return 0.0
        return min(abs(float(wrap(theta_g - a0))), abs(float(wrap(theta_g - (a0 + span)))))

    costs = [cost(r) for r in passable]
    best = int(np.argmin(costs))
    if state.region_dir_world is not None:
        prev = float(wrap(state.region_dir_world - heading))
        for i, r in enumerate(passable):
            if _in_span(prev, r[0] - SECTOR_RAD, r[1] + 2 * SECTOR_RAD):
                if costs[i] <= costs[best] + SWITCH_MARGIN_RAD:
                    best = i
                break
    a0, span, e0, e1, _, s_first, n_sec = passable[best]
    a1 = a0 + span

    # --- high-safety direction within the chosen region
    goal_in = _in_span(theta_g, a0, span)
    gs = int((theta_g + math.pi) / SECTOR_RAD) % N_SECTORS
    goal_visible = goal_in and d[gs] >= dist_g - 0.05 and d[(gs - 1) % N_SECTORS] >= dist_g - R and d[(gs + 1) % N_SECTORS] >= dist_g - R
    if goal_visible:
        situation, theta_sol = "HSGR", theta_g
    else:
        # the region's edge nearer the goal direction
        if abs(float(wrap(theta_g - a0))) <= abs(float(wrap(theta_g - a1))):
            a_disc, e_disc, s_in = a0, e0, 1.0
        else:
            a_disc, e_disc, s_in = a1, e1, -1.0
        if span > WIDE_REGION_RAD:
            situation = "HSWR"
            off = math.atan2(R + ds, max(e_disc, 1e-3)) if np.isfinite(e_disc) else 0.0
            theta_sol = a_disc + s_in * min(off, span / 2)
        else:
            situation = "HSNR"
            theta_sol = a0 + span / 2
    theta_sol = float(wrap(theta_sol))
    state.region_dir_world = float(wrap(theta_sol + heading))

    # --- security analysis around the direction of motion (real returns only)
    real = ranges < range_max - 1e-3
    surf = ranges[real] - R
    ang = angles[real]
    rel = wrap(ang - theta_sol)
    close = (surf < ds) & (np.abs(rel) < SECURITY_CONE_RAD)
    theta = theta_sol
    c = 1.0
    if close.any():
        cs, cr = surf[close], rel[close]
        side = np.sign(cr)
        ahead = np.abs(cr) < DEAD_AHEAD_RAD
        side = np.where(ahead, -state.ls1_side, side)  # an obstacle dead ahead stays on its side
        side = np.where(side == 0, -state.ls1_side, side)
        left = side > 0
        right = ~left
        closeness = np.clip(1.0 - cs / ds, 0.0, 1.0)
        push = (math.pi / 2 - np.minimum(np.abs(cr), math.pi / 2)) * closeness
        if left.any() and right.any():
            situation = "LS2"
            iL = int(np.argmax(push * left))
            iR = int(np.argmax(push * right))
            theta = theta_sol - push[iL] + push[iR]
        else:
            situation = "LS1"
            i = int(np.argmax(push))
            s = -side[i]  # away from the obstacle
            state.ls1_side = float(s)
            theta = theta_sol + s * push[i]
        front = np.abs(ang) < math.pi / 2
        clear = float(surf[front].min()) if front.any() else ds
        c = float(np.clip(clear / ds, 0.0, 1.0))
    theta = float(wrap(theta))

    # --- motion generator
    k = params["linearity"]
    w = float(np.clip(K_W * theta, -params["max_w"], params["max_w"]))
    cosv = math.cos(theta)
    v = params["max_v"] * c * (cosv**k) if cosv > 0 else 0.0
    return NDOutput(float(v), w, situation, n_valleys, theta)


def _region_max(d: np.ndarray, s_first: int, n_sec: int) -> float:
    idx = (s_first + np.arange(n_sec)) % N_SECTORS
    return float(d[idx].max())
