"""Nearness-diagram navigation (Minguez & Montano 2004), as run on the B21R.

One control step (:func:`nd_step`) takes the laser scan and the local goal in the robot frame
and returns the speed references, the situation and the number of valleys:

1. **Profile**: 360° in :data:`N_SECTORS` sectors of 2°, each the nearest return in it; sectors
   outside the laser's field of view come from a short memory of earlier returns (the local
   map of the robot's "aspect" module); where nothing was seen they read as an obstacle just
   beyond the robot (unknown space is no passage, so a blocked front gives STOP and turning
   towards a goal behind happens through the edge of the field of view).
2. **Gaps** between adjacent sectors whose distances differ by more than 2R,
   R = robot radius + size growing. **Regions** lie between consecutive gaps; a region is a
   candidate when one of its gaps rises into it, and passable when its opening is at least 2R:
   the distance from the near point of each rising gap to the nearest obstacle point on the
   region's side of it (the other jamb of a door, the wall beside a person). ``n_valleys`` counts
   the valleys: maximal runs of adjacent passable regions. The edge of unknown space is no
   gap into a region.
3. **Choice** of the passable region nearest to the goal direction, with commitment: the region
   chosen at the previous step is kept unless another is better by more than
   :data:`SWITCH_MARGIN_RAD` (without this ND flip-flops between left and right while turning).
4. **Situation**: HSGR when the goal itself is in free sight (a disc of radius R reaches it in
   a straight line); else high safety in the chosen region: HSWR (wide region, more than
   :data:`WIDE_REGION_RAD`: pass its edge nearer the goal at a clearance R + ds) or HSNR
   (narrow region: aim at its middle). Low safety overrides when a return within the security
   distance lies within :data:`SECURITY_CONE_RAD` of that direction (door jambs beside the robot
   do not count): LS1 with such returns on one side (deflect away), LS2 on both (balance the
   two deflections). STOP (v = 0, turning towards the goal) when no passable region exists.
5. **Motion generator**: ω = clip(K_ω·err, ±max_w), v = max_v · c · cos(err)^k for |err| < 90°
   (else 0), k the linearity factor. c = min(1, (clearance − :data:`STOP_MARGIN_M`) / ds), the
   clearance measured along the path the body sweeps (along the heading, and in low safety
   along the chosen direction too), and in low safety also ≤ (nearest return within
   :data:`SPEED_CONE_RAD` of the heading) / ds, but not below :data:`CREEP` while the path is
   free (door jambs beside the robot slow it, never stop it).

Fixes that keep it from deadlocking: commitment to the chosen region (above); the LS1
deflection keeps its sign for an obstacle almost dead ahead (within :data:`DEAD_AHEAD_RAD`);
the low-safety deflection stays within :data:`CLAMP_MARGIN_RAD` of the chosen region (a jamb
cannot push the robot into the wall beside the door); and when the low-safety direction is
blocked for the body itself (free path shorter than :data:`ESCAPE_CLEARANCE_M`) the nearest
direction with a free path is taken instead, so the robot never parks against an obstacle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dbnlab.navigation.params import ROBOT_RADIUS_M

N_SECTORS = 180
SECTOR_RAD = 2 * math.pi / N_SECTORS
SECTOR_CENTRES = -math.pi + (np.arange(N_SECTORS) + 0.5) * SECTOR_RAD
COS_S = np.cos(SECTOR_CENTRES)
SIN_S = np.sin(SECTOR_CENTRES)
_HALF = np.arange(1, N_SECTORS // 2 + 1)
WIDE_REGION_RAD = math.radians(60)
GOAL_REGION_RAD = math.radians(45)
"""With the goal in sight, low-safety deflections stay within this of its direction (plus the
clamp margin)."""
"""A region wider than this is "wide" (HSWR), else "narrow" (HSNR)."""
SWITCH_MARGIN_RAD = 0.6
SECURITY_CONE_RAD = math.radians(80)
DEAD_AHEAD_RAD = math.radians(15)
CLAMP_MARGIN_RAD = 0.5
PATH_MARGIN_M = 0.0
SPEED_CONE_RAD = math.radians(60)
CREEP = 0.15
ESCAPE_CLEARANCE_M = 0.15
ESCAPE_OFFSETS = np.radians(np.arange(-90, 91, 5, dtype=float))
STOP_MARGIN_M = 0.06
"""The motion generator stops (v = 0, turning only) this far before a return in its path."""
K_W = 2.0
"""Gain of the angular speed reference on the heading error (1/s)."""
PROFILE_MAX_M = 8.0
UNKNOWN_MARGIN_M = 0.1
"""Unseen sectors with nothing in the local map read R + this: unknown space is no passage."""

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
    regions: list | None = None


@dataclass(frozen=True)
class NDOutput:
    v: float
    w: float
    situation: str
    n_valleys: int
    direction: float  # robot frame, rad (the direction of motion chosen)


def profile(
    ranges: np.ndarray, angles: np.ndarray, range_max: float, memory: np.ndarray | None = None,
    unknown_m: float = PROFILE_MAX_M,
) -> tuple[np.ndarray, np.ndarray]:
    """Sector profile ``(N_SECTORS,)`` and the mask of known sectors (seen by the laser or
    holding a local-map point).

    ``ranges (B,)`` metres, ``angles (B,)`` robot frame. Returns at ``range_max`` are "free"
    (distance ``PROFILE_MAX_M``). Sectors outside the field of view take the nearest of the
    ``memory (M, 2)`` points (earlier returns, robot frame) that fall in them, else
    ``unknown_m``.
    """
    k = np.clip(((angles + math.pi) / SECTOR_RAD).astype(int), 0, N_SECTORS - 1)
    seen = np.zeros(N_SECTORS, dtype=bool)
    seen[k] = True
    d = np.full(N_SECTORS, PROFILE_MAX_M)
    r = np.where(ranges >= range_max - 1e-3, PROFILE_MAX_M, ranges)
    np.minimum.at(d, k, r)
    d[~seen] = unknown_m
    known = seen.copy()
    if memory is not None and len(memory):
        km = np.clip(((np.arctan2(memory[:, 1], memory[:, 0]) + math.pi) / SECTOR_RAD).astype(int), 0, N_SECTORS - 1)
        keep = ~seen[km]
        d[km[keep]] = PROFILE_MAX_M
        np.minimum.at(d, km[keep], np.hypot(memory[keep, 0], memory[keep, 1]))
        known[km[keep]] = True
    return d, known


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
    memory: np.ndarray | None = None,
) -> NDOutput:
    """One ND control step.

    ``ranges (B,)``, ``angles (B,)`` robot frame; ``goal (2,)`` the local goal in the robot
    frame; ``params`` the five parameters; ``state`` updated in place; ``heading`` the robot's
    world heading (to keep the chosen region across steps); ``memory (M, 2)`` earlier returns
    in the robot frame, filling the sectors the laser does not see (the local map).
    """
    sg = params["size_growing"]
    ds = params["security_distance"]
    R = ROBOT_RADIUS_M + sg
    d, known = profile(ranges, angles, range_max, memory, R + UNKNOWN_MARGIN_M)
    theta_g = math.atan2(goal[1], goal[0])
    dist_g = math.hypot(goal[0], goal[1])

    # --- gaps and regions
    jump = np.abs(d - np.roll(d, -1)) > 2 * R  # gap between sector k and k+1
    occ = d < PROFILE_MAX_M - 1e-6
    px = d * COS_S
    py = d * SIN_S
    gaps = np.flatnonzero(jump)
    regions = []  # (a0, span, e0, e1, passable, s_first, s_last)
    if len(gaps) == 0:
        if d.max() >= PROFILE_MAX_M - 1e-6:  # open all round (else enclosed: no passage)
            regions.append((-math.pi, 2 * math.pi, np.inf, np.inf, True, 0, N_SECTORS, 0))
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
            # a gap rises into the region from a known obstacle (not from unknown space)
            rising0 = d_in0 > d_out0 and known[g0]
            rising1 = d_in1 > d_out1 and known[(g1 + 1) % N_SECTORS]
            if not (rising0 or rising1):
                continue
            e0 = min(d_in0, d_out0)
            e1 = min(d_in1, d_out1)
            a1 = a0 + span
            # opening: from each rising edge's near point to the nearest obstacle on the
            # region's side (the other jamb of a door, the wall beside a person)
            width = np.inf
            if rising0:
                width = min(width, _gap_width(px, py, occ, g0, +1))
            if rising1:
                width = min(width, _gap_width(px, py, occ, (g1 + 1) % N_SECTORS, -1))
            passable = width >= 2 * R and _region_max(d, s_first, n_sec) > R + 0.05
            regions.append((a0, span, e0, e1, passable, s_first, n_sec, j))
    passable = [r for r in regions if r[4]]
    state.regions = regions
    # a valley: a maximal run of consecutive passable regions (the gaps between them are steps
    # of one opening, e.g. a corridor's walls seen at a grazing angle)
    ids = [r[7] for r in passable]
    ng = max(len(gaps), 1)
    n_valleys = sum(1 for j in ids if (j - 1) % ng not in ids) if len(ids) < ng else 1

    # --- the goal itself in free sight: go straight to it (whatever the valleys)
    gs = int((theta_g + math.pi) / SECTOR_RAD) % N_SECTORS
    real = ranges < range_max - 1e-3
    goal_visible = d[gs] >= dist_g - 0.05 and (
        path_clearance(ranges[real], angles[real], theta_g, R) >= dist_g - 0.05
    )
    if goal_visible:
        situation, theta_sol = "HSGR", theta_g
        a0, span = theta_g - GOAL_REGION_RAD, 2 * GOAL_REGION_RAD
        state.region_dir_world = None
    elif not passable:
        # no passage: stand, turning towards the goal (a goal behind comes into view)
        state.region_dir_world = None
        w = float(np.clip(K_W * theta_g, -params["max_w"], params["max_w"]))
        return NDOutput(0.0, w, "STOP", 0, theta_g)
    else:
        # --- choose the region nearest to the goal direction, with commitment
        def cost(r) -> float:
            if _in_span(theta_g, r[0], r[1]):
                return 0.0
            return min(abs(float(wrap(theta_g - r[0]))), abs(float(wrap(theta_g - (r[0] + r[1])))))

        costs = [cost(r) for r in passable]
        best = int(np.argmin(costs))
        if state.region_dir_world is not None:
            prev = float(wrap(state.region_dir_world - heading))
            for i, r in enumerate(passable):
                if _in_span(prev, r[0] - SECTOR_RAD, r[1] + 2 * SECTOR_RAD):
                    if costs[i] <= costs[best] + SWITCH_MARGIN_RAD:
                        best = i
                    break
        a0, span, e0, e1, _, s_first, n_sec, _ = passable[best]
        a1 = a0 + span
        # --- high-safety direction within the chosen region: past the edge nearer the goal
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
        state.region_dir_world = float(wrap(theta_sol + heading))
    theta_sol = float(wrap(theta_sol))
    a1 = a0 + span

    # --- security analysis around the direction of motion (real returns only)
    surf = ranges[real] - R
    ang = angles[real]
    rel = wrap(ang - theta_sol)
    close = (surf < ds) & (np.abs(rel) < SECURITY_CONE_RAD)
    theta = theta_sol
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
    if close.any():
        # the deflected direction stays inside the chosen region
        m = CLAMP_MARGIN_RAD
        rel0 = (theta - a0 + m) % (2 * math.pi)
        if not rel0 <= span + 2 * m:
            lo_d = abs(float(wrap(theta - (a0 - m))))
            hi_d = abs(float(wrap(theta - (a1 + m))))
            theta = a0 - m if lo_d <= hi_d else a1 + m
    theta = float(wrap(theta))
    rr = ranges[real]
    if close.any() and path_clearance(rr, ang, theta) < ESCAPE_CLEARANCE_M:
        # the deflected direction is blocked for the body itself: take the nearest direction
        # whose path is free (else the freest), so that LS never parks against an obstacle
        cand = theta + ESCAPE_OFFSETS
        clear = _path_clearances(rr, ang, cand)
        ok = clear >= ESCAPE_CLEARANCE_M
        i = int(np.argmin(np.where(ok, np.abs(ESCAPE_OFFSETS), np.inf))) if ok.any() else int(np.argmax(clear))
        theta = float(wrap(cand[i]))
    # speed scaling by the free distance along the path the body sweeps, in the chosen
    # direction (low safety) and along the current heading (always)
    c_path = min(path_clearance(rr, ang, 0.0), path_clearance(rr, ang, theta) if close.any() else np.inf)
    c = float(np.clip((c_path - STOP_MARGIN_M) / ds, 0.0, 1.0))
    if close.any():
        # and by the nearest return in front (not beside: door jambs), never below a creep
        # speed while the path itself is free
        front = np.abs(ang) < SPEED_CONE_RAD
        if front.any():
            c_front = float(np.clip((rr[front].min() - ROBOT_RADIUS_M) / ds, CREEP, 1.0))
            c = min(c, c_front)

    # --- motion generator
    k = params["linearity"]
    w = float(np.clip(K_W * theta, -params["max_w"], params["max_w"]))
    cosv = math.cos(theta)
    v = params["max_v"] * c * (cosv**k) if cosv > 0 else 0.0
    return NDOutput(float(v), w, situation, n_valleys, theta)


def path_clearance(ranges: np.ndarray, angles: np.ndarray, direction: float, radius: float | None = None) -> float:
    """Free distance (m) a disc of ``radius`` (default: the body) can travel along
    ``direction`` (robot frame) before touching a return; inf when nothing is in the way."""
    fwd = ranges * np.cos(angles - direction)
    lat = ranges * np.sin(angles - direction)
    rp = ROBOT_RADIUS_M + PATH_MARGIN_M if radius is None else radius
    in_path = (fwd > 0) & (np.abs(lat) < rp)
    if not in_path.any():
        return np.inf
    return float((fwd[in_path] - np.sqrt(rp * rp - lat[in_path] ** 2)).min())


def _path_clearances(ranges: np.ndarray, angles: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """:func:`_path_clearance` of the body for each of ``directions (K,)``; ``(K,)``."""
    rel = angles[None, :] - directions[:, None]
    fwd = ranges[None, :] * np.cos(rel)
    lat = ranges[None, :] * np.sin(rel)
    rp = ROBOT_RADIUS_M + PATH_MARGIN_M
    in_path = (fwd > 0) & (np.abs(lat) < rp)
    c = np.where(in_path, fwd - np.sqrt(np.maximum(rp * rp - lat * lat, 0.0)), np.inf)
    return c.min(axis=1)


def _gap_width(px: np.ndarray, py: np.ndarray, occ: np.ndarray, k: int, side: int) -> float:
    """Distance from the obstacle point of sector ``k`` to the nearest obstacle point in the
    half-turn of sectors on ``side`` (+1: increasing angles) of it; inf if none."""
    idx = (k + side * _HALF) % N_SECTORS
    idx = idx[occ[idx]]
    if len(idx) == 0:
        return np.inf
    return float(np.hypot(px[idx] - px[k], py[idx] - py[k]).min())


def _region_max(d: np.ndarray, s_first: int, n_sec: int) -> float:
    idx = (s_first + np.arange(n_sec)) % N_SECTORS
    return float(d[idx].max())
