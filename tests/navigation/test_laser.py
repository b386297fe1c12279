"""Vectorised ray casting against a scalar reference."""

from __future__ import annotations

import math

import numpy as np

from dbnlab.navigation.laser import LaserSpec, cast_rays, scan


def _ray_reference(ox, oy, a, segments, circles, rmax):
    """One ray, one object at a time, plain floats."""
    dx, dy = math.cos(a), math.sin(a)
    best = rmax
    for x0, y0, x1, y1 in segments:
        ex, ey = x1 - x0, y1 - y0
        den = dx * ey - dy * ex
        if abs(den) < 1e-12:
            continue
        t = ((x0 - ox) * ey - (y0 - oy) * ex) / den
        u = ((x0 - ox) * dy - (y0 - oy) * dx) / den
        if t >= 0 and 0 <= u <= 1:
            best = min(best, t)
    for cx, cy, r in circles:
        fx, fy = ox - cx, oy - cy
        c = fx * fx + fy * fy - r * r
        if c < 0:
            return 0.0
        b = dx * fx + dy * fy
        disc = b * b - c
        if disc < 0:
            continue
        t = -b - math.sqrt(disc)
        if t >= 0:
            best = min(best, t)
    return best


def test_cast_rays_matches_scalar_reference():
    rng = np.random.default_rng(0)
    for _ in range(20):
        segments = rng.uniform(-6, 6, size=(int(rng.integers(0, 12)), 4))
        circles = np.column_stack([rng.uniform(-6, 6, size=(6, 2)), rng.uniform(0.1, 0.8, 6)])
        origin = rng.uniform(-1, 1, 2)
        angles = rng.uniform(-np.pi, np.pi, 90)
        got = cast_rays(origin, angles, segments, circles, 8.0)
        ref = [_ray_reference(origin[0], origin[1], a, segments, circles, 8.0) for a in angles]
        np.testing.assert_allclose(got, ref, atol=1e-9)


def test_cast_rays_known_geometry():
    # a wall at x = 2 and a circle of radius 0.5 at (0, 3)
    segs = np.array([[2.0, -5.0, 2.0, 5.0]])
    circ = np.array([[0.0, 3.0, 0.5]])
    r = cast_rays(np.zeros(2), np.array([0.0, np.pi / 2, np.pi, np.pi / 4]), segs, circ, 8.0)
    np.testing.assert_allclose(r, [2.0, 2.5, 8.0, 2 * math.sqrt(2)], atol=1e-12)


def test_scan_noise_dropouts_and_dtype():
    spec = LaserSpec()
    segs = np.array([[2.0, -50.0, 2.0, 50.0]])
    r = scan(np.zeros(3), spec, segs, np.zeros((0, 3)), rng=np.random.default_rng(1))
    assert r.dtype == np.float32 and r.shape == (181,)
    assert np.all((r >= 0) & (r <= spec.range_max))
    front = np.abs(spec.angles) < 0.3
    ok = r[front] < spec.range_max
    err = r[front][ok] - 2.0 / np.cos(spec.angles[front][ok])
    assert abs(err.mean()) < 0.01 and 0.005 < err.std() < 0.03


def test_beam_layout_runs_right_to_left_through_straight_ahead():
    a = LaserSpec().angles
    assert a[0] == -np.pi / 2 and a[90] == 0.0 and a[-1] == np.pi / 2  # exact, not just close


def test_a_ray_from_inside_a_circle_reads_zero():
    circ = np.array([[0.1, 0.0, 0.5], [3.0, 0.0, 0.5]])
    r = cast_rays(np.zeros(2), np.array([0.0, np.pi / 2, np.pi]), np.zeros((0, 4)), circ, 8.0)
    np.testing.assert_array_equal(r, [0.0, 0.0, 0.0])


def test_a_ray_through_either_end_of_a_segment_or_starting_on_it_hits_it():
    none = np.zeros((0, 3))
    ray = np.array([0.0])
    for seg in ([2.0, 0.0, 2.0, -1.0], [2.0, 1.0, 2.0, 0.0]):  # the ray meets the first, then the last end
        np.testing.assert_array_equal(cast_rays(np.zeros(2), ray, np.array([seg]), none, 8.0), [2.0])
    on_wall = cast_rays(np.array([2.0, 0.0]), ray, np.array([[2.0, -1.0, 2.0, 1.0]]), none, 8.0)
    np.testing.assert_array_equal(on_wall, [0.0])


def test_scan_beams_turn_with_the_robot_heading():
    # one small circle to the world's +y; the robot faces +y, then -x: it is ahead, then to the right
    circ = np.array([[0.0, 2.0, 0.1]])
    spec = LaserSpec(noise_std=0.0, dropout_p=0.0)
    none = np.zeros((0, 4))
    ahead = scan(np.array([0.0, 0.0, np.pi / 2]), spec, none, circ, rng=np.random.default_rng(0))
    right = scan(np.array([0.0, 0.0, np.pi]), spec, none, circ, rng=np.random.default_rng(0))
    assert int(np.argmin(ahead)) == 90 and ahead[90] == np.float32(1.9)
    assert int(np.argmin(right)) == 0 and right[0] == np.float32(1.9)


def test_scan_no_return_beams_read_exactly_range_max_and_dropouts_occur():
    spec = LaserSpec(dropout_p=0.2)
    segs = np.array([[2.0, -0.5, 2.0, 0.5]])  # only the beams within ±14° see the wall
    rng = np.random.default_rng(3)
    rs = np.stack([scan(np.zeros(3), spec, segs, np.zeros((0, 3)), rng=rng) for _ in range(50)])
    sees = np.abs(spec.angles) < math.atan(0.5 / 2.0)  # beams -14° .. 14°
    assert (rs[:, ~sees] == np.float32(spec.range_max)).all()  # no noise on a no-return beam
    dropped = (rs[:, sees] == np.float32(spec.range_max)).mean()
    assert 0.12 < dropped < 0.28  # dropouts read range_max, at about their rate


def test_scan_noise_never_reads_below_zero():
    spec = LaserSpec(noise_std=0.05, dropout_p=0.0)
    circ = np.array([[0.3, 0.0, 0.295]])  # 5 mm ahead: noise would often go negative
    r = scan(np.zeros(3), spec, np.zeros((0, 4)), circ, rng=np.random.default_rng(0))
    assert r[90] >= 0.0 and (r >= 0).all() and (r[85:96] == 0).any()


def test_leaving_out_objects_beyond_the_range_reads_the_same_ranges(monkeypatch):
    """Beyond PREFILTER_MIN objects, those wholly out of range are left out before casting:
    the ranges are bit for bit those of casting against every object (random scenes, objects
    on both sides of the range, long and short segments)."""
    from dbnlab.navigation import laser
    from dbnlab.navigation.world import segment_box_gap_sq

    rng = np.random.default_rng(0)
    left_out = 0
    for trial in range(60):
        n_seg, n_circ = (int(x) for x in rng.integers(65, 300, 2))
        seg = rng.uniform(-20, 20, (n_seg, 4))
        if trial % 2:
            seg[:, 2:] = seg[:, :2] + rng.uniform(-1, 1, (n_seg, 2))
        circles = np.c_[rng.uniform(-20, 20, (n_circ, 2)), rng.uniform(0.05, 1.5, n_circ)]
        origin = rng.uniform(-10, 10, 2)
        angles = rng.uniform(-np.pi, np.pi) + LaserSpec().angles
        range_max = float(rng.uniform(1, 10))
        left_out += int((segment_box_gap_sq(origin, seg) > range_max * range_max).sum())
        filtered = cast_rays(origin, angles, seg, circles, range_max)
        monkeypatch.setattr(laser, "PREFILTER_MIN", 10**9)
        every = cast_rays(origin, angles, seg, circles, range_max)
        monkeypatch.undo()
        np.testing.assert_array_equal(filtered, every, err_msg=f"scene {trial}")
    assert left_out > 1000  # the scenes exercise the filter
