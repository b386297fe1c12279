"""Features on constructed scenes and raw logs (dbnlab.features.extract)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from rawfactory import ANGLES, N_BEAMS, RANGE_MAX, make_raw, ray_box

from dbnlab.errors import DataError
from dbnlab.features import variables as V
from dbnlab.features.extract import (
    WINDOW,
    compute_features,
    count_segments,
    extract_segments,
    scan_tick_features,
    window_index,
    window_max,
    window_mean,
    window_median,
    window_mode,
)


def _ray_circle(cx: float, cy: float, radius: float) -> np.ndarray:
    """Ranges from the origin to a circle (RANGE_MAX where a beam misses)."""
    d = np.stack([np.cos(ANGLES), np.sin(ANGLES)], axis=1)
    b = d @ np.array([cx, cy])
    disc = b**2 - (cx**2 + cy**2 - radius**2)
    hit = (disc >= 0) & (b > 0)
    return np.where(hit, b - np.sqrt(np.maximum(disc, 0)), RANGE_MAX)


def test_nearest_obstacle_at_known_bearing_and_distance():
    bearing, dist, radius = np.deg2rad(30.0), 1.5, 0.2
    centre = (dist + radius) * np.array([np.cos(bearing), np.sin(bearing)])
    ranges = _ray_circle(*centre, radius)[None, :]
    f = scan_tick_features(ranges, ANGLES, np.array([RANGE_MAX]))
    assert f["obstacle_distance"][0] == pytest.approx(dist, abs=0.01)
    assert f["obstacle_angle"][0] == pytest.approx(bearing, abs=np.deg2rad(1.0))
    # on the right side the bearing is negative
    right = _ray_circle(centre[0], -centre[1], radius)[None, :]
    g = scan_tick_features(right, ANGLES, np.array([RANGE_MAX]))
    assert g["obstacle_angle"][0] == pytest.approx(-bearing, abs=np.deg2rad(1.0))


def test_no_return_gives_range_max_and_missing_angle():
    f = scan_tick_features(np.full((1, N_BEAMS), RANGE_MAX), ANGLES, np.array([RANGE_MAX]))
    assert f["obstacle_distance"][0] == RANGE_MAX
    assert np.isnan(f["obstacle_angle"][0])
    assert f["cluttering"][0] == 0.0
    assert f["segments"][0] == 0


def test_cluttering_is_heavier_in_front():
    front = _ray_circle(1.0, 0.0, 0.3)[None, :]
    side = _ray_circle(0.0, 1.0, 0.3)[None, :]
    cf = scan_tick_features(front, ANGLES, np.array([RANGE_MAX]))["cluttering"][0]
    cs = scan_tick_features(side, ANGLES, np.array([RANGE_MAX]))["cluttering"][0]
    assert cf > cs > 0
    narrow = ray_box(-1.0, 1.5, -0.6, 0.6)[None, :]
    open_ = ray_box(-1.0, 7.0, -3.0, 3.0)[None, :]
    assert (scan_tick_features(narrow, ANGLES, np.array([RANGE_MAX]))["cluttering"][0]
            > scan_tick_features(open_, ANGLES, np.array([RANGE_MAX]))["cluttering"][0])


@pytest.mark.parametrize("noise", [0.0, 0.015])
def test_three_walls_have_three_segments(noise):
    rng = np.random.default_rng(3)
    base = ray_box(-1e-3, 3.0, -1.0, 1.0)  # dead end: right wall, front wall, left wall
    for _ in range(20):
        r = base + rng.normal(0, noise, N_BEAMS)
        r[rng.random(N_BEAMS) < 0.01] = RANGE_MAX  # dropouts
        segs = extract_segments(r, ANGLES, RANGE_MAX)
        assert len(segs) == 3, segs
        assert segs[0][0] <= 2 and segs[-1][1] >= N_BEAMS - 3


def test_segments_open_wall_and_gap():
    # a single wall ahead, the rest no return: one segment
    r = np.full(N_BEAMS, RANGE_MAX)
    r[60:121] = 2.0 / np.cos(ANGLES[60:121])
    assert count_segments(r, ANGLES, RANGE_MAX) == 1
    # cut in two by an opening
    r[88:93] = RANGE_MAX
    assert count_segments(r, ANGLES, RANGE_MAX) == 2


W = 5  # a window long enough to tell means, maxima and modes apart


def test_default_window_is_two_seconds():
    assert WINDOW == 5  # 5 ticks of 0.4 s


def test_v_is_window_mean_and_dv_window_max():
    n = 12
    v = np.array([0.0, 0.1, 0.3, 0.3, 0.2, 0.6, 0.6, 0.6, 0.6, 0.6, 0.1, 0.1])
    raw = make_raw(n, v=v, w=np.zeros(n))
    f = compute_features(raw, window=W)
    for i in range(n):
        lo = max(0, i - W + 1)
        assert f["v"].iloc[i] == pytest.approx(v[lo:i + 1].mean())
        prev = np.r_[0.0, v][lo:i + 1]  # the run starts from rest
        assert f["dv"].iloc[i] == pytest.approx(np.max(np.abs(v[lo:i + 1] - prev)) / 0.4)
    assert f["dw"].eq(0).all()


def test_windows_are_causal_and_do_not_cross_runs():
    a = make_raw(15, run_id="a", rng=np.random.default_rng(1))
    b = make_raw(8, run_id="b", rng=np.random.default_rng(2))
    both = compute_features(pd.concat([a, b], ignore_index=True))
    fa, fb = compute_features(a), compute_features(b)
    cols = [c for c in V.OBSERVED]
    pd.testing.assert_frame_equal(both.iloc[:15][cols].reset_index(drop=True), fa[cols])
    pd.testing.assert_frame_equal(both.iloc[15:][cols].reset_index(drop=True), fb[cols])
    # a prefix gives the same rows as the whole run
    pd.testing.assert_frame_equal(compute_features(a.iloc[:6])[cols], fa.iloc[:6][cols])
    assert list(both.columns) == list(V.FEATURE_COLUMNS)


def test_mission_achieved_is_monotone_fraction():
    path = np.array([10, 9, 8, 9.5, 6, 4, 2, 3, 0.5, 0.0])
    f = compute_features(make_raw(len(path), path=path), window=W)
    m = f["mission_achieved"].to_numpy()
    assert m[0] == 0 and m[-1] == 1.0
    assert (np.diff(m) >= 0).all()
    assert m[3] == pytest.approx(0.2)  # the running maximum holds over the replanning bump
    gd = f["goal_delta"].to_numpy()
    assert gd[0] == 0 and gd[2] == pytest.approx((0 - 1 - 1) / 3 / 0.4)


def test_window_mode_ties_to_most_recent():
    codes = np.array([0, 1, 1, 0, 2, -1])
    idx = np.array([[1, 0, -1], [2, 1, 0], [3, 2, 1], [4, 3, 2], [5, 4, 3], [5, -1, -1]])
    assert window_mode(codes, idx).tolist() == [1, 1, 1, 2, 2, -1]


def test_nan_bursts_become_missing_not_filled():
    raw = make_raw(20)
    raw.loc[5:12, "v"] = np.nan  # 8 ticks > window
    raw.loc[3, "range_090"] = np.nan
    raw.loc[15, "max_v"] = np.nan
    raw.loc[16, "adequacy"] = None
    f = compute_features(raw, window=W)
    assert f["v"].iloc[5:5 + W - 1].notna().all()  # older ticks of the window remain
    assert f["v"].iloc[5 + W - 1:13].isna().all()
    assert f["v"].iloc[13:].notna().all()
    assert np.isnan(f["max_v"].iloc[15]) and f["max_v"].drop(index=15).notna().all()
    assert pd.isna(f["adequacy"].iloc[16])
    assert f["segments"].notna().all()


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: d.drop(columns=["nd_valleys"]), r"missing column\(s\) \['nd_valleys'\]"),
        (lambda d: d.drop(columns=[c for c in d.columns if c.startswith("range_")]), "no scan columns"),
        (lambda d: d.drop(columns=["range_010"]), "not contiguous"),
        (lambda d: d.assign(status=["bogus"] * len(d)), "unknown value 'bogus'"),
        (lambda d: d.assign(t=d["t"].where(d.index < 5, d["t"] + 0.4)), "expected 0.4 s ticks"),
        (lambda d: d.assign(v=np.nan), "column 'v' of run 'train-00-000' has no finite value"),
        (lambda d: d.assign(range_005=-1.0), "negative range"),
        (lambda d: pd.concat([d.iloc[:3], d.iloc[3:].assign(run_id="b"), d.iloc[:3]]), "not contiguous"),
        (lambda d: d.iloc[:0], "empty raw log"),
        (lambda d: d.assign(v=d["v"].where(d.index != 4, 1e308)),
         r"column 'v': value 1e\+308 at row 4 .* beyond the physical limit of 50"),
        (lambda d: d.assign(w=d["w"].where(d.index != 2, -np.inf)), r"column 'w': value -inf at row 2"),
        (lambda d: d.assign(path_remaining_m=d["path_remaining_m"].where(d.index != 7, np.inf)),
         r"column 'path_remaining_m': value inf at row 7"),
        (lambda d: d.assign(size_growing=d["size_growing"].where(d.index != 3, np.inf)),
         r"column 'size_growing': inf at row 3 is not one of its levels"),
    ],
)
def test_bad_raw_logs_raise_clear_errors(mutate, match):
    raw = mutate(make_raw(10))
    with pytest.raises(DataError, match=match):
        compute_features(raw, where="run.parquet")


def test_run_shorter_than_window_gets_expanding_windows():
    raw = make_raw(2, v=[0.2, 0.4])
    f = compute_features(raw, window=W)
    assert len(f) == 2
    assert f["v"].tolist() == pytest.approx([0.2, 0.3])
    assert f["dv"].tolist() == pytest.approx([0.5, 0.5])


def _window_oracle(ticks, window):
    """The windowed features by the module docstring, as plain loops over each row's past ticks
    of the same run: ``{feature: (N,)}`` (categorical ones as codes, -1 missing)."""
    run = ticks["run"]
    n = len(run)

    def change(x, first):
        out = np.empty(n)
        for i in range(n):
            out[i] = first[i] if i == 0 or run[i - 1] != run[i] else x[i] - x[i - 1]
        return out

    def stat(values, fn, missing=np.nan):
        """fn of the known values among the row's window, most recent first (codes: >= 0)."""
        out = np.empty(n, dtype=np.asarray(missing).dtype)
        for i in range(n):
            past = [values[j] for j in range(i, max(i - window, -1), -1) if run[j] == run[i]]
            kept = [x for x in past if (x >= 0 if missing == -1 else np.isfinite(x))]
            out[i] = fn(kept) if kept else missing
        return out

    def mode(kept):  # kept: most recent first; ties go to the most recent
        best = max(kept.count(x) for x in kept)
        return next(x for x in kept if kept.count(x) == best)

    v, w, p = ticks["v"], ticks["w"], ticks["path_remaining_m"]
    valleys = np.where(np.isfinite(ticks["nd_valleys"]), ticks["nd_valleys"], -1)
    return {
        "cluttering": stat(ticks["cluttering"], np.mean),
        "obstacle_distance": stat(ticks["obstacle_distance"], np.mean),
        "segments": stat(ticks["segments"], np.mean),
        "obstacle_angle": stat(ticks["obstacle_angle"], np.median),
        "v": stat(v, np.mean),
        "w": stat(w, np.mean),
        "dv": stat(np.abs(change(v, v)) / 0.4, max),
        "dw": stat(np.abs(change(w, w)) / 0.4, max),
        "goal_delta": stat(change(p, np.zeros(n)) / 0.4, np.mean),
        "valleys": np.where(stat(valleys, mode, -1) >= 0, stat(valleys, mode, -1), np.nan),
        "strategy": stat(ticks["nd_situation"], mode, -1),
    }


@pytest.mark.parametrize("window", [1, 2, 4, 5])
def test_window_features_are_statistics_of_each_rows_own_past_ticks(window):
    from dbnlab.features.extract import tick_columns, window_columns

    rng = np.random.default_rng(window)
    runs = []
    for k, n in enumerate((2, 9, 13)):
        # the nearest return jumps around (the angle's median has something to do), one tick
        # sees nothing at all (a missing angle)
        scan = rng.uniform(0.4, RANGE_MAX, size=(n, N_BEAMS))
        raw = make_raw(n, run_id=f"r{k}", rng=rng, scan=scan, path=10 - np.cumsum(rng.uniform(0, 0.3, n)))
        raw["nd_valleys"] = rng.integers(0, 3, n).astype(float)
        runs.append(raw)
    raw = pd.concat(runs, ignore_index=True)
    raw.loc[5, [c for c in raw.columns if c.startswith("range_")]] = RANGE_MAX
    raw.loc[[6, 7, 12], "v"] = np.nan
    raw.loc[[8, 9, 10, 11], "w"] = np.nan  # a burst as long as most windows
    raw.loc[[3, 15], "path_remaining_m"] = np.nan
    raw.loc[[4, 13], "nd_valleys"] = np.nan
    raw.loc[[10, 11, 20], "nd_situation"] = None
    ticks = tick_columns(raw)
    angle = ticks["obstacle_angle"]
    assert np.isnan(angle[5]) and np.unique(angle[np.isfinite(angle)]).size > 10
    got = window_columns(ticks, window=window)
    for name, expected in _window_oracle(ticks, window).items():
        np.testing.assert_allclose(np.asarray(got[name], dtype=float), np.asarray(expected, dtype=float),
                                   rtol=1e-12, atol=1e-12, err_msg=name)


def test_window_statistics_of_signed_values_with_gaps():
    # the statistics themselves, on values of both signs with missing ones, over the windows of
    # three runs (one shorter than the window)
    rng = np.random.default_rng(7)
    run = np.repeat([0, 1, 2], [3, 11, 8])
    start = np.maximum.accumulate(np.where(np.r_[True, run[1:] != run[:-1]], np.arange(len(run)), 0))
    x = rng.normal(-1.0, 2.0, len(run))
    x[rng.random(len(run)) < 0.25] = np.nan
    codes = rng.integers(-1, 3, len(run))
    for window in (1, 4, 6):
        idx = window_index(start, window)
        got = {"mean": window_mean(x, idx), "max": window_max(x, idx), "median": window_median(x, idx)}
        for i in range(len(run)):
            rows = [j for j in range(i, i - window, -1) if j >= 0 and run[j] == run[i]]
            assert [j for j in idx[i] if j >= 0] == rows
            known = x[rows][np.isfinite(x[rows])]
            for name, fn in (("mean", np.mean), ("max", np.max), ("median", np.median)):
                if known.size:
                    assert got[name][i] == pytest.approx(fn(known), rel=1e-12), (name, window, i)
                else:
                    assert np.isnan(got[name][i]), (name, window, i)
            valid = [c for c in codes[rows] if c >= 0]
            top = max((valid.count(c) for c in valid), default=0)
            want = next((c for c in valid if valid.count(c) == top), -1)  # most recent of the most frequent
            assert window_mode(codes, idx)[i] == want, (window, i)


def test_cluttering_weighs_each_sectors_nearest_return_by_its_bearing():
    from dbnlab.features.extract import CLUTTER_RANGE_M, CLUTTER_SECTORS

    width = np.pi / CLUTTER_SECTORS  # the 180-degree scan in sectors of 20 degrees
    centres = ANGLES[0] + (np.arange(CLUTTER_SECTORS) + 0.5) * width
    weight = (1 + np.cos(centres)) / 2

    def clutter(ranges):
        return scan_tick_features(np.asarray(ranges)[None, :], ANGLES, np.array([RANGE_MAX]))["cluttering"][0]

    def one_sector(s, *distances):
        """Returns in sector s only, at the given distances (the rest no return)."""
        r = np.full(N_BEAMS, RANGE_MAX)
        inside = np.flatnonzero(np.abs(ANGLES - centres[s]) < width / 2 - np.deg2rad(2))
        r[inside] = distances[0]
        for k, d in enumerate(distances[1:]):
            r[inside[k::len(distances)]] = d
        return r

    # the same distance all around: 1 - d / cap, whatever the weights
    for d in (0.0, 0.75, 1.5, CLUTTER_RANGE_M, 5.0):
        assert clutter(np.full(N_BEAMS, d)) == pytest.approx(max(0.0, 1 - d / CLUTTER_RANGE_M), abs=1e-12)
    # one sector alone: its weight times 1 - d / cap, over the sum of the weights
    for s in range(CLUTTER_SECTORS):
        assert clutter(one_sector(s, 1.2)) == pytest.approx(weight[s] * (1 - 1.2 / 3.0) / weight.sum(), rel=1e-9)
        # only the sector's nearest return counts
        assert clutter(one_sector(s, 1.2, 2.5, 7.0)) == pytest.approx(clutter(one_sector(s, 1.2)), rel=1e-12)
    # left and right alike: a mirrored scan is as cluttered (no return on the beams that lie
    # on a sector edge, each counted in the sector to its left)
    r = np.random.default_rng(3).uniform(0.3, RANGE_MAX, N_BEAMS)
    r[::N_BEAMS // CLUTTER_SECTORS] = RANGE_MAX
    assert clutter(r[::-1]) == pytest.approx(clutter(r), rel=1e-12)


def test_a_run_that_starts_at_the_goal_has_achieved_its_mission():
    # no path left from the start: mission achieved 1 throughout (not 0 / 0)
    f = compute_features(make_raw(4, path=np.zeros(4)), window=W)
    assert f["mission_achieved"].tolist() == [1.0, 1.0, 1.0, 1.0]
    # the first finite remaining path is the reference when the log starts without one
    f = compute_features(make_raw(4, path=[np.nan, 8.0, 6.0, 2.0]), window=W)
    m = f["mission_achieved"].to_numpy()
    assert np.isnan(m[0]) and m[1:].tolist() == pytest.approx([0.0, 0.25, 0.75])

