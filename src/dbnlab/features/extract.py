"""Sliding-window features from a raw navigation log (paper §2.2), one row per 2.5 Hz tick.

Input: a raw log in the schema of :mod:`dbnlab.rawlog` (``docs/raw-log.md``), one run or several
runs one after another (``run_id`` separates them). ``truth_*`` columns are never read. Output of
:func:`compute_features`: one row per raw tick, columns ``run``, ``t`` and the 19 observed
variables of :mod:`dbnlab.features.variables` -- continuous values for the scalars, strings for
the categorical ones.

Windows
-------
Every window is *causal*: the feature at tick t uses ticks t-W+1 .. t of the same run only, with
W = :data:`WINDOW` (5 ticks = 2 s). The first W-1 ticks of a run use the ticks available so far
(an expanding window), so a run shorter than a window still gets one row per tick, each computed
from the ticks before it and never from another run. Because windows only look back, the rows of
a prefix of a run are exactly the first rows of the whole run (:mod:`dbnlab.features.dataset`'s
online path relies on it).

Per tick first (the scan is used tick by tick, the robot moves between scans):

- ``obstacle_distance``, ``obstacle_angle``: range and bearing (robot frame, 0 ahead, + left) of
  the nearest laser return; dropouts and "no return" beams read ``scan_range_max`` and are
  ignored. With no return at all the distance is ``scan_range_max`` and the angle missing.
- ``cluttering``: the scan's field of view cut into :data:`CLUTTER_SECTORS` sectors; in each, the
  distance d_s of the nearest return capped at :data:`CLUTTER_RANGE_M`; cluttering
  = sum_s w_s (1 - d_s / cap) / sum_s w_s with weights w_s = (1 + cos(sector angle)) / 2, so the
  sector ahead weighs 1 and the sides 1/2. 0: nothing within the cap, 1: touching all around.
- ``segments``: number of line segments in the scan by split-and-merge (:func:`extract_segments`).

Then over the window:

- ``obstacle_distance``, ``cluttering``, ``segments``: window means;
  ``obstacle_angle``: window median (robust to the nearest point jumping for one tick);
- ``valleys``: window mode of ND's ``nd_valleys`` (ties: the most recent value);
- ``v``, ``w``: window means of the odometry speeds;
- ``dv``, ``dw``: window maxima of ``|x[t] - x[t-1]| / 0.4 s``; a run starts from rest, so the
  first tick's change is ``|x[0]| / 0.4 s`` (the paper takes the maximum, for its PID controller);
- ``goal_delta``: window mean of the change of ``path_remaining_m`` per second (0 at a run's first
  tick), negative while approaching the goal;
- ``mission_achieved``: 1 - path_remaining / path_remaining at the run's first tick, clipped to
  [0, 1], as a running maximum (it only grows, so its ten steps change at most nine times);
- ``strategy``: window mode of ``nd_situation`` (ties: the most recent);
- ``mission_status``, ``adequacy`` and the five parameters: their values at the tick.

Bad input
---------
A frame that is not a raw log -- a missing column, no or non-contiguous scan columns, unknown
categorical values, a time step other than 0.4 s inside a run, a run's rows not contiguous, a
numeric column without a single finite value in a run, negative ranges -- raises
:class:`~dbnlab.errors.DataError` naming the column, run and row. Bursts of NaN are tolerated and
never filled in: a NaN scan beam reads as no return; a NaN in ``v``, ``w`` or
``path_remaining_m`` is skipped by the window statistics, and a window without one finite value
gives a missing (NaN) feature; a NaN parameter or categorical value gives a missing value at that
tick. Missing values stay missing through discretisation (the model marginalises them).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
import pandas as pd

from dbnlab.errors import DataError
from dbnlab.features import variables as V
from dbnlab.rawlog import (
    ADEQUACIES,
    ND_SITUATIONS,
    PARAMETER_COLUMNS,
    STATUSES,
    TICK_S,
    parameter_level_problem,
    scan_columns,
)

WINDOW: int = 5
"""Default window length in ticks (5 x 0.4 s = 2 s), causal. The window sets how smooth the
discrete signals are. Measured first on 120 random-schedule runs: same-as-before was right on
77 % of the steps with a 1-tick window, 82 % with 2, 86 % with 3 and 88 % with 5 (the paper's
robot: 65 %), and the decision layer did better with the 2-s window (efficient behaviour 80 %
success against 60 % with 1 tick), hence the default. On the report's 240 runs (Table 1 and
``reports/table1_window1.csv``, same structure and folds) same-as-before is right on 77.2 %
with 1 tick and 87.1 % with 5, and the learned DBN gains +2.5 and +0.6 points over it."""

CLUTTER_SECTORS: int = 9
"""Sectors of the scan's field of view for the cluttering (20 degrees each for a 180-degree scan)."""

CLUTTER_RANGE_M: float = 3.0
"""Distances beyond this do not count as clutter."""

SPLIT_TOLERANCE_M: float = 0.10
"""Split-and-merge: a segment is split where a point lies farther than this from its chord, and two
neighbours are merged when one line fits both within it (about 6 sigma of the 1.5 cm range noise: chords start at noisy points)."""

MIN_SEGMENT_POINTS: int = 4
"""Pieces with fewer laser points are noise (or a leg), not segments."""

GAP_M: float = 0.2
"""Consecutive points farther apart than ``max(GAP_M, GAP_BEAMS * range * beam spacing)`` start
a new cluster (an occlusion or an opening); a single dropout inside a wall does not."""

GAP_BEAMS: float = 5.0

MAX_DROPOUT_RUN: int = 2
"""More consecutive beams without a return than this always start a new cluster (an opening)."""

_NO_RETURN_EPS = 1e-3

RAW_NUMERIC: tuple[str, ...] = (
    "t", "v", "w", "path_remaining_m", *PARAMETER_COLUMNS, "nd_valleys",
    "scan_angle_min", "scan_angle_increment", "scan_range_max",
)
RAW_CATEGORICAL: dict[str, tuple[str, ...]] = {
    "nd_situation": ND_SITUATIONS,
    "status": STATUSES,
    "adequacy": ADEQUACIES,
}
REQUIRED_COLUMNS: tuple[str, ...] = ("run_id", *RAW_NUMERIC, *RAW_CATEGORICAL)
"""Raw-log columns the features read (plus the scan ``range_NNN``)."""

PHYSICAL_LIMITS: dict[str, float] = {"v": 50.0, "w": 50.0, "path_remaining_m": 1e6, "nd_valleys": 1e4}
"""The largest magnitude a measured column can hold (m/s, rad/s, m, a count): a value beyond
it (or infinite) is a corrupt record, not a missing one (NaN is missing)."""


# ---------------------------------------------------------------------------------- checks
def _runs(raw: pd.DataFrame, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Run label per row and the first row of each row's run, both ``(N,)``."""
    run = raw["run_id"]
    if run.isna().any():
        i = int(np.flatnonzero(run.isna().to_numpy())[0])
        raise DataError(f"{where}: column 'run_id': missing value at row {i}")
    run = run.astype(str).to_numpy()
    is_start = np.r_[True, run[1:] != run[:-1]]
    labels = run[is_start]
    if len(set(labels.tolist())) != len(labels):
        seen: set[str] = set()
        dup = next(lab for lab in labels if lab in seen or seen.add(lab))
        raise DataError(f"{where}: column 'run_id': rows of run {dup!r} are not contiguous")
    start_of_row = np.maximum.accumulate(np.where(is_start, np.arange(len(run)), 0))
    return run, start_of_row


def check_raw(raw: pd.DataFrame, where: str = "raw log") -> list[str]:
    """Check what the features need of a raw log; return its scan columns in beam order.

    Raises :class:`DataError` naming ``where``, the column, run and row (see the module docstring
    for what is an error and what is tolerated).
    """
    return _check_raw(raw, where).scans


class _Checked(NamedTuple):
    """What :func:`_check_raw` read of a raw log, checked."""

    scans: list[str]  # the range_NNN columns, in beam order
    ranges: np.ndarray  # (n_rows, n_beams) float, NaN: missing
    numeric: dict[str, np.ndarray]  # the RAW_NUMERIC columns, float, NaN: missing
    codes: dict[str, np.ndarray]  # the RAW_CATEGORICAL columns, int64 index into their values, -1: missing
    run: np.ndarray  # run label per row (str)


def _check_raw(raw: pd.DataFrame, where: str) -> _Checked:
    """:func:`check_raw`, and the columns it checked as arrays (:class:`_Checked`)."""
    if not isinstance(raw, pd.DataFrame):
        raise DataError(f"{where}: expected a pandas DataFrame, got {type(raw).__name__}")
    if len(raw) == 0:
        raise DataError(f"{where}: empty raw log (no rows)")
    missing = [c for c in REQUIRED_COLUMNS if c not in raw.columns]
    if missing:
        raise DataError(f"{where}: missing column(s) {missing} (see docs/raw-log.md)")
    scans = scan_columns(raw.columns)
    if not scans:
        raise DataError(f"{where}: no scan columns range_000 ... range_NNN")
    expected = [f"range_{i:03d}" for i in range(len(scans))]
    if scans != expected:
        bad = next(a for a, b in zip(scans, expected) if a != b)
        raise DataError(f"{where}: scan columns not contiguous from range_000: found {bad!r}")
    dtypes = dict(zip(raw.columns, raw.dtypes))
    verdict: dict[object, bool] = {}
    for col in (*RAW_NUMERIC, *scans):
        dt = dtypes[col]
        if dt not in verdict:
            verdict[dt] = pd.api.types.is_numeric_dtype(dt) and not pd.api.types.is_bool_dtype(dt)
        if not verdict[dt]:
            raise DataError(f"{where}: column {col!r} must be numeric, has dtype {dt}")
    codes = {col: _checked_codes(raw[col], allowed, col, where) for col, allowed in RAW_CATEGORICAL.items()}
    run, start = _runs(raw, where)
    # every numeric column in one conversion (a table of a few rows costs the same per column
    # read as one of thousands); each column and the scan then as contiguous arrays
    block = raw[[*RAW_NUMERIC, *scans]].to_numpy(dtype=float, na_value=np.nan)
    k = len(RAW_NUMERIC)
    by_col = np.ascontiguousarray(block[:, :k].T)
    numeric = {col: by_col[i] for i, col in enumerate(RAW_NUMERIC)}
    ranges = np.ascontiguousarray(block[:, k:])
    for col in ("t", "scan_angle_min", "scan_angle_increment", "scan_range_max"):
        a = numeric[col]
        if not np.isfinite(a).all():
            i = int(np.flatnonzero(~np.isfinite(a))[0])
            raise DataError(f"{where}: column {col!r}: non-finite value at row {i} (run {run[i]!r})")
    if (numeric["scan_range_max"] <= 0).any():
        i = int(np.flatnonzero(numeric["scan_range_max"] <= 0)[0])
        raise DataError(f"{where}: column 'scan_range_max': non-positive at row {i}")
    t = numeric["t"]
    cont = start[1:] != np.arange(1, len(t))
    bad = cont & (np.abs(np.diff(t) - TICK_S) > 1e-6)
    if bad.any():
        i = int(np.flatnonzero(bad)[0]) + 1
        raise DataError(
            f"{where}: column 't': run {run[i]!r} steps from {t[i - 1]:.6g} s to {t[i]:.6g} s at "
            f"row {i}; expected {TICK_S} s ticks (a gap in the log: split the run or fill the ticks)"
        )
    for col in ("scan_angle_min", "scan_angle_increment", "scan_range_max"):
        a = numeric[col]
        bad = cont & (a[1:] != a[:-1])
        if bad.any():
            i = int(np.flatnonzero(bad)[0]) + 1
            raise DataError(f"{where}: column {col!r}: changes within run {run[i]!r} at row {i}")
    neg = ranges < 0
    if neg.any():
        i, j = (int(k) for k in np.argwhere(neg)[0])
        raise DataError(f"{where}: column {scans[j]!r}: negative range {ranges[i, j]} at row {i}")
    starts = np.flatnonzero(np.r_[True, run[1:] != run[:-1]])
    bounds = np.r_[starts, len(run)]
    for col in ("v", "w", "path_remaining_m", "nd_valleys", *PARAMETER_COLUMNS):
        finite = np.isfinite(numeric[col])
        n_finite = np.add.reduceat(finite.astype(np.int64), starts)
        if (n_finite == 0).any():
            k = int(np.flatnonzero(n_finite == 0)[0])
            raise DataError(
                f"{where}: column {col!r} of run {run[starts[k]]!r} has no finite value "
                f"(rows {bounds[k]}..{bounds[k + 1] - 1})"
            )
    for col, limit in PHYSICAL_LIMITS.items():
        over = np.abs(numeric[col]) > limit  # inf too; NaN compares False and stays missing
        if over.any():
            i = int(np.flatnonzero(over)[0])
            raise DataError(f"{where}: column {col!r}: value {numeric[col][i]:g} at row {i} (run {run[i]!r}) "
                            f"beyond the physical limit of {limit:g} in magnitude (NaN marks a missing value)")
    for col in ("path_remaining_m", "nd_valleys", *PARAMETER_COLUMNS):  # lengths, counts, settings
        neg = numeric[col] < 0  # NaN compares False: a missing value stays missing
        if neg.any():
            i = int(np.flatnonzero(neg)[0])
            raise DataError(f"{where}: column {col!r}: negative value {numeric[col][i]:g} at row {i} "
                            f"(run {run[i]!r}); it is never below 0")
    for col in PARAMETER_COLUMNS:
        problem = parameter_level_problem(col, numeric[col])
        if problem:
            raise DataError(f"{where}: {problem}")
    return _Checked(scans, ranges, numeric, codes, run)


def _checked_codes(values: pd.Series, allowed: tuple[str, ...], col: str, where: str) -> np.ndarray:
    """int64 index of each value of the raw column ``col`` in ``allowed``, -1 where missing;
    :class:`DataError` at the first value that is not allowed."""
    if pd.api.types.is_numeric_dtype(values.dtype) and not values.isna().all():
        raise DataError(f"{where}: column {col!r} must hold strings, has dtype {values.dtype}")
    if isinstance(values.dtype, pd.CategoricalDtype) and tuple(map(str, values.cat.categories)) == allowed:
        return values.cat.codes.to_numpy(dtype=np.int64)
    lookup = {v: i for i, v in enumerate(allowed)}
    vals = values.to_numpy(dtype=object, na_value=None)
    codes = np.fromiter((-1 if v is None else lookup.get(v, -2) for v in vals), dtype=np.int64, count=len(vals))
    bad = codes == -2
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DataError(
            f"{where}: column {col!r}: unknown value {vals[i]!r} at row {i}; allowed {list(allowed)}"
        )
    return codes


# ---------------------------------------------------------------------------------- the scan
def _points(ranges: np.ndarray, angles: np.ndarray, range_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the beams with a return and their points ``(n, 2)`` in the robot frame."""
    r = np.asarray(ranges, dtype=float)
    idx = np.flatnonzero(np.isfinite(r) & (r < range_max - _NO_RETURN_EPS))
    pts = np.column_stack([r[idx] * np.cos(angles[idx]), r[idx] * np.sin(angles[idx])])
    return idx, pts


def _chord_distances(pts: np.ndarray) -> np.ndarray:
    """Distance of every point to the line through the first and last points, ``(n,)``."""
    d = pts[-1] - pts[0]
    norm = float(np.hypot(d[0], d[1]))
    rel = pts - pts[0]
    if norm < 1e-12:
        return np.hypot(rel[:, 0], rel[:, 1])
    return np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / norm


def _line_fit_residual(pts: np.ndarray) -> float:
    """Largest distance of the points to their total-least-squares line."""
    c = pts - pts.mean(axis=0)
    _, vecs = np.linalg.eigh(c.T @ c)
    normal = vecs[:, 0]
    return float(np.max(np.abs(c @ normal)))


def extract_segments(
    ranges: np.ndarray,
    angles: np.ndarray,
    range_max: float,
    *,
    tolerance: float = SPLIT_TOLERANCE_M,
    min_points: int = MIN_SEGMENT_POINTS,
) -> list[tuple[int, int]]:
    """Line segments of one scan by split-and-merge.

    ``ranges`` and ``angles`` have shape ``(B,)``. Beams without a return (``>= range_max``, NaN)
    are skipped; the remaining points are cut into clusters at gaps (:data:`GAP_M`,
    :data:`GAP_BEAMS`, :data:`MAX_DROPOUT_RUN`); each cluster is split recursively at the point farthest from its chord
    while that distance exceeds ``tolerance``; neighbouring pieces are merged when one
    total-least-squares line fits the interior points of both (all but the two outermost, which
    may lie on the next wall) within ``tolerance``; pieces with fewer than ``min_points``
    points are dropped. Returns ``(first beam, last beam)`` per segment, in beam order.
    """
    angles = np.asarray(angles, dtype=float)
    idx, pts = _points(ranges, angles, range_max)
    if len(idx) < min_points:
        return []
    r = np.hypot(pts[:, 0], pts[:, 1])
    step = np.abs(np.diff(angles[idx]))
    beam = np.min(np.abs(np.diff(angles))) if len(angles) > 1 else 0.0
    spacing = step * np.maximum(r[:-1], r[1:])
    skipped = np.round(step / max(beam, 1e-12)).astype(int) - 1
    gaps = (np.hypot(*np.diff(pts, axis=0).T) > np.maximum(GAP_M, GAP_BEAMS * spacing)) | (
        skipped > MAX_DROPOUT_RUN
    )
    bounds = np.r_[0, np.flatnonzero(gaps) + 1, len(idx)]
    pieces: list[tuple[int, int]] = []
    for c0, c1 in zip(bounds[:-1], bounds[1:]):
        stack = [(int(c0), int(c1) - 1)]
        found: list[tuple[int, int]] = []
        while stack:
            s, e = stack.pop()
            if e - s + 1 < min_points:
                continue
            d = _chord_distances(pts[s:e + 1])
            k = int(np.argmax(d))
            if d[k] > tolerance and 0 < k < e - s:
                stack.append((s + k, e))
                stack.append((s, s + k))
            else:
                found.append((s, e))
        found.sort()
        merged: list[tuple[int, int]] = []
        for seg in found:
            if merged and merged[-1][1] >= seg[0] - 1:
                cand = (merged[-1][0], seg[1])
                # interior points only: a piece may end on the first point of the next wall
                if _line_fit_residual(pts[cand[0] + 1:cand[1]]) <= tolerance:
                    merged[-1] = cand
                    continue
            merged.append(seg)
        pieces.extend(merged)
    return [(int(idx[s]), int(idx[e])) for s, e in pieces]


def count_segments(ranges: np.ndarray, angles: np.ndarray, range_max: float) -> int:
    """Number of line segments in one scan (:func:`extract_segments`)."""
    return len(extract_segments(ranges, angles, range_max))


def scan_tick_features(ranges: np.ndarray, angles: np.ndarray, range_max: np.ndarray) -> dict[str, np.ndarray]:
    """Per-tick scan features.

    ``ranges`` ``(T, B)`` metres, ``angles`` ``(T, B)`` or ``(B,)`` radians in the robot frame,
    ``range_max`` ``(T,)``. Returns ``{"obstacle_distance", "obstacle_angle", "cluttering",
    "segments"}``, each ``(T,)`` float (see the module docstring).
    """
    ranges = np.asarray(ranges, dtype=float)
    T, B = ranges.shape
    angles = np.broadcast_to(np.asarray(angles, dtype=float), (T, B))
    range_max = np.asarray(range_max, dtype=float).reshape(T)
    valid = np.isfinite(ranges) & (ranges < range_max[:, None] - _NO_RETURN_EPS)
    rv = np.where(valid, ranges, np.inf)
    j = np.argmin(rv, axis=1)
    rows = np.arange(T)
    seen = valid.any(axis=1)
    distance = np.where(seen, rv[rows, j], range_max)
    angle = np.where(seen, angles[rows, j], np.nan)

    lo, hi = angles[:, :1], angles[:, -1:]
    span = np.maximum(hi - lo, 1e-9)
    sector = np.clip(((angles - lo) / span * CLUTTER_SECTORS).astype(int), 0, CLUTTER_SECTORS - 1)
    capped = np.minimum(rv, CLUTTER_RANGE_M)
    clutter = np.zeros(T)
    weight_sum = np.zeros(T)
    for s in range(CLUTTER_SECTORS):
        d_s = np.where(sector == s, capped, CLUTTER_RANGE_M).min(axis=1)
        centre = lo[:, 0] + (s + 0.5) / CLUTTER_SECTORS * span[:, 0]
        w_s = (1.0 + np.cos(centre)) / 2.0
        clutter += w_s * (1.0 - d_s / CLUTTER_RANGE_M)
        weight_sum += w_s
    clutter = clutter / weight_sum

    segments = np.array(
        [count_segments(ranges[i], angles[i], float(range_max[i])) for i in range(T)], dtype=float
    )
    return {
        "obstacle_distance": distance,
        "obstacle_angle": angle,
        "cluttering": clutter,
        "segments": segments,
    }


# ---------------------------------------------------------------------------------- windows
def mission_achieved(path_remaining: np.ndarray, start_of_row: np.ndarray) -> np.ndarray:
    """``mission_achieved`` per row: the running maximum, within each run, of the fraction of
    the run's first finite remaining path done (clipped to [0, 1]; 1 when that path is 0; NaN
    where the path is unknown). ``start_of_row[i]``: the first row of row i's run."""
    p = np.asarray(path_remaining, dtype=float)
    out = np.full(len(p), np.nan)
    bounds = [*np.flatnonzero(np.r_[True, np.diff(start_of_row) != 0]), len(p)]
    for a, b in zip(bounds[:-1], bounds[1:]):
        seg = p[a:b]
        finite = np.flatnonzero(np.isfinite(seg))
        first = seg[finite[0]] if len(finite) else np.nan
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(first > 0, 1.0 - seg / first, 1.0)
        frac = np.where(np.isfinite(seg), np.clip(frac, 0.0, 1.0), np.nan)
        out[a:b] = np.where(np.isnan(frac), np.nan, np.fmax.accumulate(frac))
    return out


def window_index(start_of_row: np.ndarray, window: int) -> np.ndarray:
    """Rows of each row's causal window, ``(N, window)``: column k is row i-k, ``-1`` where that
    row lies before the start of the run (``start_of_row[i]`` is the first row of row i's run)."""
    n = len(start_of_row)
    idx = np.arange(n)[:, None] - np.arange(window)[None, :]
    return np.where(idx >= np.asarray(start_of_row)[:, None], idx, -1)


def _gather(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    ext = np.append(np.asarray(values, dtype=float), np.nan)
    return ext[idx]  # -1 picks the appended NaN


def window_mean(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """NaN-skipping mean over each window, ``(N,)``; NaN where a window has no finite value."""
    w = _gather(values, idx)
    ok = np.isfinite(w)
    n = ok.sum(axis=1)
    s = np.where(ok, w, 0.0).sum(axis=1)
    return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def window_max(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """NaN-skipping maximum over each window, ``(N,)``."""
    w = _gather(values, idx)
    ok = np.isfinite(w)
    m = np.where(ok, w, -np.inf).max(axis=1)
    return np.where(ok.any(axis=1), m, np.nan)


def window_median(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """NaN-skipping median over each window, ``(N,)``."""
    w = _gather(values, idx)
    ok = np.isfinite(w)
    srt = np.sort(np.where(ok, w, np.inf), axis=1)
    n = ok.sum(axis=1)
    rows = np.arange(len(w))
    lo = srt[rows, np.maximum((n - 1) // 2, 0)]
    hi = srt[rows, np.maximum(n // 2, 0)]
    return np.where(n > 0, (lo + hi) / 2.0, np.nan)


def window_mode(codes: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Most frequent non-negative code in each window, ties to the most recent, ``(N,)`` int;
    ``-1`` where a window has no valid code."""
    ext = np.append(np.asarray(codes, dtype=np.int64), -1)
    w = ext[idx]  # (N, W), column 0 = current row
    ok = w >= 0
    counts = ((w[:, :, None] == w[:, None, :]) & ok[:, None, :]).sum(axis=2)
    counts = np.where(ok, counts, 0)
    best = np.argmax(counts, axis=1)  # first maximum = most recent among ties
    out = w[np.arange(len(w)), best]
    return np.where(ok.any(axis=1), out, -1)


def _change(x: np.ndarray, is_start: np.ndarray, first: np.ndarray) -> np.ndarray:
    prev = np.r_[np.nan, x[:-1]]
    return np.where(is_start, first, x - prev)


# ---------------------------------------------------------------------------------- features
CATEGORICAL_FEATURES: tuple[str, ...] = ("mission_status", "strategy", "adequacy")
"""The categorical features; their states are the values of the raw columns ``status``,
``nd_situation`` and ``adequacy`` (:data:`RAW_CATEGORICAL`), in the same order."""


def tick_columns(raw: pd.DataFrame, *, where: str = "raw log") -> dict[str, np.ndarray]:
    """Checked per-tick quantities before windowing, one array per column: the raw columns the
    features use and the per-tick scan features, one row per raw row; the categorical columns
    (``nd_situation``, ``status``, ``adequacy``) as int64 codes into their values in
    :data:`RAW_CATEGORICAL` (-1: missing). The batch path windows them at once
    (:func:`compute_features`), the online path a window's worth at a time."""
    checked = _check_raw(raw, where)
    num = checked.numeric
    angles = num["scan_angle_min"][:, None] + num["scan_angle_increment"][:, None] * np.arange(len(checked.scans))[None, :]
    scan = scan_tick_features(checked.ranges, angles, num["scan_range_max"])
    cols: dict[str, np.ndarray] = {"run": checked.run, "t": num["t"]}
    for col in ("v", "w", "path_remaining_m", "nd_valleys", *PARAMETER_COLUMNS):
        cols[col] = num[col]
    cols.update(scan)
    cols.update(checked.codes)
    return cols


def window_columns(ticks: Mapping[str, np.ndarray], *, window: int = WINDOW) -> dict[str, np.ndarray]:
    """The 19 features (and ``run``, ``t``) as arrays from :func:`tick_columns` output;
    the categorical features as int64 codes into their states (-1: missing), ``mission_achieved``
    over the rows given."""
    if window < 1:
        raise DataError(f"feature window must be at least 1 tick, got {window}")
    run = ticks["run"]
    is_start = np.r_[True, run[1:] != run[:-1]]
    start_of_row = np.maximum.accumulate(np.where(is_start, np.arange(len(run)), 0))
    idx = window_index(start_of_row, window)
    f: dict[str, np.ndarray] = {"run": run, "t": ticks["t"]}
    for p in PARAMETER_COLUMNS:
        f[p] = ticks[p]
    f["cluttering"] = window_mean(ticks["cluttering"], idx)
    f["obstacle_angle"] = window_median(ticks["obstacle_angle"], idx)
    f["obstacle_distance"] = window_mean(ticks["obstacle_distance"], idx)
    f["segments"] = window_mean(ticks["segments"], idx)
    valleys = ticks["nd_valleys"]
    vcodes = np.where(np.isfinite(valleys), np.nan_to_num(valleys, nan=-1.0), -1).astype(np.int64)
    vmode = window_mode(vcodes, idx)
    f["valleys"] = np.where(vmode >= 0, vmode, np.nan).astype(float)
    v = ticks["v"]
    w = ticks["w"]
    f["v"] = window_mean(v, idx)
    f["w"] = window_mean(w, idx)
    f["dv"] = window_max(np.abs(_change(v, is_start, v)) / TICK_S, idx)
    f["dw"] = window_max(np.abs(_change(w, is_start, w)) / TICK_S, idx)
    p = ticks["path_remaining_m"]
    f["goal_delta"] = window_mean(_change(p, is_start, np.zeros_like(p)) / TICK_S, idx)
    f["mission_achieved"] = mission_achieved(p, start_of_row)
    f["mission_status"] = np.asarray(ticks["status"], dtype=np.int64)
    f["strategy"] = window_mode(ticks["nd_situation"], idx)
    f["adequacy"] = np.asarray(ticks["adequacy"], dtype=np.int64)
    return f


def compute_features(raw: pd.DataFrame, *, window: int = WINDOW, where: str = "raw log") -> pd.DataFrame:
    """Sliding-window features of a raw log, one row per raw tick, aligned with ``raw``'s index.

    Columns :data:`dbnlab.features.variables.FEATURE_COLUMNS`: ``run`` (the ``run_id``), ``t``,
    then the 19 variables -- floats for the scalars and parameters (NaN = missing), pandas
    categoricals for ``mission_status``, ``strategy`` and ``adequacy``. ``where`` names the input
    in error messages.
    """
    f = window_columns(tick_columns(raw, where=where), window=window)
    cols = {c: pd.Categorical.from_codes(f[c], categories=list(V.BY_NAME[c].states))
            if c in CATEGORICAL_FEATURES else f[c] for c in V.FEATURE_COLUMNS}
    return pd.DataFrame(cols, index=raw.index)
