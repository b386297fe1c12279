"""The laser: a SICK-like 180° front scanner, analytic ray casting vectorised over beams and
objects (ray–segment and ray–circle as outer products), range noise and dropouts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dbnlab.navigation.world import segment_box_gap_sq


@dataclass(frozen=True)
class LaserSpec:
    """Beam layout and noise. Beam ``i`` points at ``angle_min + i * increment`` in the robot
    frame (right to left)."""

    n_beams: int = 181
    angle_min: float = -np.pi / 2
    increment: float = np.pi / 180
    range_max: float = 8.0
    noise_std: float = 0.015
    dropout_p: float = 0.01

    @property
    def angles(self) -> np.ndarray:
        """Beam angles in the robot frame, ``(n_beams,)``."""
        return self.angle_min + self.increment * np.arange(self.n_beams)


PREFILTER_MIN = 64
"""Beyond this many segments (circles), those wholly farther than ``range_max`` from the
origin are left out before the rays are cast: a ray would meet them beyond ``range_max``, which
the reading is capped at, so the ranges are the same."""


def cast_rays(
    origin: np.ndarray,
    angles: np.ndarray,
    segments: np.ndarray,
    circles: np.ndarray,
    range_max: float,
) -> np.ndarray:
    """Exact distance along each ray to the first segment or circle, ``range_max`` if none.

    ``origin (2,)``, ``angles (B,)`` in the world frame, ``segments (S, 4)`` as ``x0, y0, x1,
    y1``, ``circles (C, 3)`` as ``x, y, r``. Returns ``(B,)``. A ray starting inside a circle
    reads 0.
    """
    dx = np.cos(angles)
    dy = np.sin(angles)
    best = np.full(angles.shape, float(range_max))
    if len(segments) > PREFILTER_MIN:
        segments = segments[segment_box_gap_sq(origin, segments) <= range_max * range_max]
    if len(circles) > PREFILTER_MIN:
        circles = circles[np.hypot(circles[:, 0] - origin[0], circles[:, 1] - origin[1])
                          - circles[:, 2] <= range_max]
    if len(segments):
        ax = segments[:, 0] - origin[0]
        ay = segments[:, 1] - origin[1]
        ex = segments[:, 2] - segments[:, 0]
        ey = segments[:, 3] - segments[:, 1]
        denom = dx[:, None] * ey[None, :] - dy[:, None] * ex[None, :]  # cross(d, e)  (B, S)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / denom
            t = (ax * ey - ay * ex)[None, :] * inv  # cross(a - p, e) / cross(d, e)
            u = (ax[None, :] * dy[:, None] - ay[None, :] * dx[:, None]) * inv  # cross(a - p, d) / ...
        hit = (np.abs(denom) > 1e-12) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
        t = np.where(hit, t, np.inf)
        best = np.minimum(best, t.min(axis=1))
    if len(circles):
        px = origin[0] - circles[:, 0]
        py = origin[1] - circles[:, 1]
        b = dx[:, None] * px[None, :] + dy[:, None] * py[None, :]  # (B, C)
        c = px * px + py * py - circles[:, 2] ** 2  # (C,)
        disc = b * b - c[None, :]
        sq = np.sqrt(np.maximum(disc, 0.0))
        t = -b - sq
        t = np.where(c[None, :] < 0.0, 0.0, t)
        ok = (disc >= 0.0) & ((t >= 0.0) | (c[None, :] < 0.0))
        t = np.where(ok, t, np.inf)
        best = np.minimum(best, t.min(axis=1))
    return best


def scan(
    pose: np.ndarray,
    spec: LaserSpec,
    segments: np.ndarray,
    circles: np.ndarray,
    *,
    rng: np.random.Generator,
) -> np.ndarray:
    """One noisy scan from ``pose (3,)``: ``(n_beams,)`` float32 ranges, dropouts and no-return
    beams at ``range_max``."""
    r = cast_rays(pose[:2], pose[2] + spec.angles, segments, circles, spec.range_max)
    noisy = r + spec.noise_std * rng.standard_normal(r.shape)
    drop = rng.random(r.shape) < spec.dropout_p
    out = np.where(drop | (r >= spec.range_max), spec.range_max, np.clip(noisy, 0.0, spec.range_max))
    return out.astype(np.float32)
