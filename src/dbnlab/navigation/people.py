"""People: social-force walkers (Helbing & Molnár 1995, simplified), vectorised over people.

Each person walks its waypoints at its preferred speed (relaxation time :data:`TAU_S`), pauses
``pause_s`` at each waypoint, and is pushed away from other people, walls, obstacles and (when
attentive) the robot (when attentive, and only once within its ``notice_m``) by exponential repulsions. A person with one waypoint, or with speed 0, stands near its first.
Small random forces give the jitter of real walkers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dbnlab.navigation.world import (
    PersonSpec,
    World,
    box_gap_sq,
    closest_on_segments,
    point_segment_distance,
    segment_box_gap_sq,
)

TAU_S = 0.5
A_PEOPLE, B_PEOPLE = 2.0, 0.3
A_WALL, B_WALL = 3.0, 0.15
A_ROBOT, B_ROBOT = 8.0, 0.5
ROBOT_LOOKAHEAD_S = 1.0
SIDESTEP = 1.5
JITTER = 0.3
WAYPOINT_REACHED_M = 0.35
MAX_SPEED_FACTOR = 1.3


STAND_RETURN_SPEED = 0.3
"""A person with speed 0 (who stands, whatever its waypoints) steps back to its place at this
speed (m/s) when pushed away from it; one who stands with a speed of its own uses that."""


WALL_REACH_M = 2.0
"""Walls and box edges push a person only from nearer than this."""
PAIRS_NEAR_MIN = 8192
"""Beyond this many person x segment pairs (large maps: the format allows 2,000 walls and 64
people), the wall forces are computed on the pairs that can be within :data:`WALL_REACH_M`
only (:func:`wall_forces_near`); below it, on every pair. Beyond this many person x circle
pairs, the circles' forces are summed by :func:`circle_forces` (same forces, fewer
temporaries)."""


GRID_MAX_ENTRIES = 2_000_000
"""A :class:`SegmentGrid` holds at most this many (cell, segment) entries (16 MB); beyond it
(long walls across a large map) the near pairs are found among all pairs."""


@dataclass(frozen=True)
class SegmentGrid:
    """The segments ``(S, 4)`` listed by the square cells of side :data:`WALL_REACH_M` that
    their bounding box, grown by the reach, overlaps: a person's cell lists every segment whose
    box is within reach of it, and a few more (:meth:`near_pairs`)."""

    segments: np.ndarray
    origin: np.ndarray  # (2,) lower corner of cell (0, 0)
    shape: tuple[int, int]  # (nx, ny)
    starts: np.ndarray  # (nx * ny + 1,) the cell's entries are members[starts[c]:starts[c + 1]]
    members: np.ndarray  # segment indices, increasing within each cell

    @classmethod
    def build(cls, segments: np.ndarray, max_entries: int = GRID_MAX_ENTRIES) -> SegmentGrid | None:
        """The grid of ``segments``, or ``None`` when it would hold more than ``max_entries``."""
        segs = np.asarray(segments, dtype=float)  # the caller's own array when it is one (Crowd.update)
        if len(segs) == 0:
            return None
        cell = WALL_REACH_M
        grow = WALL_REACH_M + 0.01  # beyond the reach: no rounding can leave a near pair out
        lo = np.column_stack([np.minimum(segs[:, 0], segs[:, 2]), np.minimum(segs[:, 1], segs[:, 3])]) - grow
        hi = np.column_stack([np.maximum(segs[:, 0], segs[:, 2]), np.maximum(segs[:, 1], segs[:, 3])]) + grow
        origin = lo.min(axis=0)
        first = np.floor((lo - origin) / cell).astype(np.int64)
        last = np.floor((hi - origin) / cell).astype(np.int64)
        nx, ny = (int(v) + 1 for v in last.max(axis=0))
        width = last - first + 1  # (S, 2) cells along x and y
        counts = width[:, 0] * width[:, 1]
        total = int(counts.sum())
        if total > max_entries or nx * ny > max_entries:
            return None
        seg = np.repeat(np.arange(len(segs)), counts)
        local = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        ix = first[seg, 0] + local % width[seg, 0]
        iy = first[seg, 1] + local // width[seg, 0]
        cells = iy * nx + ix
        order = np.lexsort((seg, cells))
        starts = np.zeros(nx * ny + 1, dtype=np.int64)
        np.cumsum(np.bincount(cells, minlength=nx * ny), out=starts[1:])
        return cls(segs, origin, (nx, ny), starts, seg[order])

    def near_pairs(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(person, segment)`` index arrays of the pairs whose bounding-box distance is below
        :data:`WALL_REACH_M`, ordered by person then segment: the pairs, in the order, of
        ``np.nonzero(segment_box_gap_sq(pos, segments) < WALL_REACH_M ** 2)``."""
        nx, ny = self.shape
        ij = np.floor((pos - self.origin) / WALL_REACH_M)
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        c = np.where(inside, ij[:, 1] * nx + ij[:, 0], 0).astype(np.int64)
        begin = self.starts[c]
        counts = np.where(inside, self.starts[c + 1] - begin, 0)
        total = int(counts.sum())
        pi = np.repeat(np.arange(len(pos)), counts)
        si = self.members[np.arange(total) + np.repeat(begin - (np.cumsum(counts) - counts), counts)]
        near = box_gap_sq(pos[pi], self.segments[si]) < WALL_REACH_M * WALL_REACH_M
        return pi[near], si[near]


def wall_forces_near(pos: np.ndarray, radius: np.ndarray, segments: np.ndarray,
                     grid: SegmentGrid | None = None) -> np.ndarray:
    """``(P, 2)``: the sum of the wall repulsions on each person at ``pos (P, 2)`` (radii
    ``(P,)``) from the segments ``(S, 4)``, evaluated on the (person, segment) pairs whose
    bounding-box distance is below :data:`WALL_REACH_M` (the others push with 0). The same
    forces as on every pair, summed in another order. ``grid`` (the :class:`SegmentGrid` of
    these segments) finds the pairs from each person's cell instead of among all pairs: the
    same pairs in the same order, so the same forces to the last bit (on a 60 x 40 m office of
    1,539 wall pieces with 64 people, a 151 s navigation took 3.96 s with it, 4.66 s without)."""
    if grid is not None:
        pi, si = grid.near_pairs(pos)
    else:
        pi, si = np.nonzero(segment_box_gap_sq(pos, segments) < WALL_REACH_M * WALL_REACH_M)
    out = np.zeros((len(pos), 2))
    if pi.size == 0:
        return out
    a = segments[si, :2]
    p = pos[pi]
    diff = p - closest_on_segments(p, a, segments[si, 2:] - a)
    d = _norm(diff, axis=1)
    mag = np.where(d < WALL_REACH_M, A_WALL * np.exp((radius[pi] - d) / B_WALL), 0.0)
    push = mag[:, None] * diff / np.maximum(d, 1e-6)[:, None]
    out[:, 0] = np.bincount(pi, weights=push[:, 0], minlength=len(pos))
    out[:, 1] = np.bincount(pi, weights=push[:, 1], minlength=len(pos))
    return out


def circle_forces(pos: np.ndarray, radius: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """``(P, 2)``: the sum of the repulsions on each person at ``pos (P, 2)`` (radii ``(P,)``)
    from the circles ``(C, 3)`` (x, y, r), each of magnitude ``A_WALL exp((radius - gap) /
    B_WALL)`` away from the circle's centre, on every pair. The same forces as the crowd's
    small-map arithmetic, with the x and y components summed apart and no ``(P, C, 2)``
    temporaries. On the heaviest map the format accepts (64 people, 2,000 circles, 2,000
    walls), 20 s of simulation took 3.2 to 4.1 s with it and 4.9 to 5.7 s without (three runs
    each, twice)."""
    dx = pos[:, 0:1] - circles[None, :, 0]
    dy = pos[:, 1:2] - circles[None, :, 1]
    dc = np.sqrt(dx * dx + dy * dy)
    mag = A_WALL * np.exp((radius[:, None] - (dc - circles[None, :, 2])) / B_WALL)
    w = mag / np.maximum(dc, 1e-6)
    return np.column_stack([np.add.reduce(w * dx, axis=1), np.add.reduce(w * dy, axis=1)])


def _norm(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Euclidean norms along ``axis``: ``np.linalg.norm(x, axis=axis)`` of a float array, the
    same arithmetic without its dispatch."""
    return np.sqrt(np.add.reduce(x * x, axis=axis))


@dataclass
class Crowd:
    """State of all people: ``pos (P, 2)``, ``vel (P, 2)``, ``radius (P,)``, target waypoint
    index ``(P,)``, direction along the waypoint list ``(P,)``, remaining pause ``(P,)``."""

    specs: tuple[PersonSpec, ...]
    pos: np.ndarray
    vel: np.ndarray
    radius: np.ndarray
    speed: np.ndarray
    target: np.ndarray
    step: np.ndarray
    pause: np.ndarray
    attentive: np.ndarray
    notice: np.ndarray
    waypoints: np.ndarray = field(init=False, repr=False)  # (P, most waypoints, 2), padded
    standing: np.ndarray = field(init=False, repr=False)  # (P,) one waypoint or speed 0: stands near the first
    grid: SegmentGrid | None = field(default=None, repr=False)  # of the world's segments (large maps)

    def __post_init__(self) -> None:
        n_wp = max((len(s.waypoints) for s in self.specs), default=1)
        self.waypoints = np.zeros((len(self.specs), n_wp, 2))
        for i, s in enumerate(self.specs):
            self.waypoints[i, : len(s.waypoints)] = np.asarray(s.waypoints, dtype=float).reshape(-1, 2)
        self.standing = np.array([s.stands for s in self.specs], dtype=bool)

    @classmethod
    def from_world(cls, world: World, *, rng: np.random.Generator) -> Crowd:
        specs = world.people
        P = len(specs)
        pos = np.array([s.waypoints[0] for s in specs], dtype=float).reshape(P, 2)
        pos = pos + 0.05 * rng.standard_normal((P, 2))
        speed = np.array([s.speed for s in specs], dtype=float) * rng.uniform(0.85, 1.15, P)
        target = np.array([0 if s.stands else 1 for s in specs], dtype=int)
        grid = SegmentGrid.build(world.segments) if P * len(world.segments) > PAIRS_NEAR_MIN else None
        return cls(
            specs=specs, pos=pos, vel=np.zeros((P, 2)),
            radius=np.array([s.radius for s in specs], dtype=float), speed=speed, target=target,
            step=np.ones(P, dtype=int), pause=np.zeros(P),
            attentive=np.array([s.attentive for s in specs], dtype=bool),
            notice=np.array([s.notice_m for s in specs], dtype=float), grid=grid,
        )

    def __len__(self) -> int:
        return len(self.specs)

    def goals(self) -> np.ndarray:
        """Current target waypoint of each person, ``(P, 2)``."""
        return self.waypoints[np.arange(len(self.specs)), self.target]

    def update(
        self,
        dt: float,
        segments: np.ndarray,
        circles: np.ndarray,
        robot_pos: np.ndarray,
        robot_vel: np.ndarray,
        robot_radius: float,
        *,
        rng: np.random.Generator,
    ) -> None:
        """Advance all people by ``dt`` seconds."""
        P = len(self)
        if P == 0:
            return
        goals = self.goals()
        to_goal = goals - self.pos
        dist = _norm(to_goal, axis=1)
        # waypoint reached: pause, then the next one
        reached = dist < WAYPOINT_REACHED_M
        for i in np.flatnonzero(reached & (self.pause <= 0)):
            wps = self.specs[i].waypoints
            if self.standing[i]:
                continue
            self.pause[i] = self.specs[i].pause_s
            nxt = self.target[i] + self.step[i]
            if self.specs[i].loop:
                nxt %= len(wps)
            elif nxt < 0 or nxt >= len(wps):
                self.step[i] = -self.step[i]
                nxt = self.target[i] + self.step[i]
            self.target[i] = nxt
        goals = self.goals()
        to_goal = goals - self.pos
        dist = _norm(to_goal, axis=1)
        standing = self.standing
        # one who stands steps back to its place at its own speed (speed 0: at STAND_RETURN_SPEED)
        back = np.where(self.speed > 0, self.speed, STAND_RETURN_SPEED)
        desired_speed = np.where(standing, np.minimum(back, dist), self.speed)
        desired_speed = np.where(self.pause > 0, 0.0, desired_speed)
        e = to_goal / np.maximum(dist, 1e-6)[:, None]
        force = (desired_speed[:, None] * e - self.vel) / TAU_S
        # people-people
        if P > 1:
            diff = self.pos[:, None, :] - self.pos[None, :, :]
            dd = _norm(diff, axis=-1)
            np.fill_diagonal(dd, np.inf)
            rr = self.radius[:, None] + self.radius[None, :]
            mag = A_PEOPLE * np.exp((rr - dd) / B_PEOPLE)
            force += (mag[..., None] * diff / np.maximum(dd, 1e-6)[..., None]).sum(axis=1)
        # walls and box edges
        if len(segments) and P * len(segments) > PAIRS_NEAR_MIN:
            grid = self.grid if self.grid is not None and self.grid.segments is segments else None
            force += wall_forces_near(self.pos, self.radius, segments, grid)
        elif len(segments):
            d, cp = point_segment_distance(self.pos, segments)
            diff = self.pos[:, None, :] - cp
            mag = A_WALL * np.exp((self.radius[:, None] - d) / B_WALL)
            mag = np.where(d < WALL_REACH_M, mag, 0.0)
            force += (mag[..., None] * diff / np.maximum(d, 1e-6)[..., None]).sum(axis=1)
        if len(circles) and P * len(circles) > PAIRS_NEAR_MIN:
            force += circle_forces(self.pos, self.radius, circles)
        elif len(circles):
            diff = self.pos[:, None, :] - circles[None, :, :2]
            dc = _norm(diff, axis=-1)
            d = dc - circles[None, :, 2]
            mag = A_WALL * np.exp((self.radius[:, None] - d) / B_WALL)
            force += (mag[..., None] * diff / np.maximum(dc, 1e-6)[..., None]).sum(axis=1)
        # the robot, anticipated a little ahead
        ahead = robot_pos + ROBOT_LOOKAHEAD_S * robot_vel
        diff = self.pos - ahead
        dr = _norm(diff, axis=1)
        mag = A_ROBOT * np.exp((self.radius + robot_radius - dr) / B_ROBOT)
        n = diff / np.maximum(dr, 1e-6)[:, None]
        # walking towards the robot: also step aside to one's right
        heading = self.vel / np.maximum(_norm(self.vel, axis=1), 1e-6)[:, None]
        towards = np.clip(-(heading * n).sum(1), 0.0, 1.0)
        right = np.column_stack([heading[:, 1], -heading[:, 0]])
        push = mag[:, None] * n + SIDESTEP * (mag * towards)[:, None] * right
        aware = self.attentive & (dr - self.radius - robot_radius < self.notice)
        force += np.where(aware[:, None], push, 0.0)
        force += JITTER * rng.standard_normal((P, 2))
        vel = self.vel + dt * force
        sp = _norm(vel, axis=1)
        cap = np.maximum(self.speed * MAX_SPEED_FACTOR, 0.3)
        vel *= np.minimum(1.0, cap / np.maximum(sp, 1e-9))[:, None]
        vel = np.where(((self.pause > 0) | (standing & (dist < 0.3)))[:, None], vel * 0.5, vel)
        self.vel = vel
        self.pos = self.pos + dt * vel
        self.pause = np.maximum(self.pause - dt, 0.0)
