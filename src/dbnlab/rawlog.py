"""The raw navigation log: the table every stage after the simulator reads.

One parquet file per run, ``<out>/raw/<run_id>.parquet``, one row per 2.5 Hz tick (0.4 s), plus
``<out>/runs.csv`` (one row per run). A real robot's logs written in this schema take the same
path through features, learning and decision as the simulator's. The full description, with
units, is ``docs/raw-log.md``; this module is its executable form.

Columns prefixed ``truth_`` are simulator ground truth (zone, nearest person, ...), for analysis
and plots only: the features, model and decision code must never read them
(:func:`observable_columns` drops them).

This module is stage-neutral: it imports nothing from the simulator or later stages.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from dbnlab.errors import DataError
from dbnlab.fileio import atomic_write, name_problem

TICK_S: float = 0.4
"""Log period (s): 2.5 Hz."""

RATE_HZ: float = 2.5

PARAMETER_COLUMNS: tuple[str, ...] = (
    "size_growing",
    "security_distance",
    "max_v",
    "max_w",
    "linearity",
)
"""The five controller parameters in force, physical units (m, m, m/s, rad/s, 1)."""

ND_SITUATIONS: tuple[str, ...] = ("HSGR", "HSWR", "HSNR", "LS1", "LS2", "STOP")
STATUSES: tuple[str, ...] = ("begin", "normal", "end", "fail")
ADEQUACIES: tuple[str, ...] = ("good", "aggressive", "shy")
FAIL_CAUSES: tuple[str, ...] = ("collision", "estop", "fail_button", "timeout", "time_limit")
"""Values of ``runs.csv``'s ``fail_cause`` for a failed run ("" for a successful one)."""

BEGIN_S: float = 2.0
"""Rows with ``t < BEGIN_S`` have status ``begin`` (unless the run already ended)."""

# name -> (kind, unit, description). kind: "str", "float", "int".
COLUMNS: dict[str, tuple[str, str, str]] = {
    "run_id": ("str", "", "run identifier, equal to the file stem"),
    "t": ("float", "s", "time since the start of the run, 0, 0.4, 0.8, ..."),
    "x": ("float", "m", "odometry x (noisy, drifting), map frame"),
    "y": ("float", "m", "odometry y, map frame"),
    "theta": ("float", "rad", "odometry heading in (-pi, pi], map frame"),
    "v": ("float", "m/s", "measured linear speed (odometry)"),
    "w": ("float", "rad/s", "measured angular speed (odometry)"),
    "goal_x": ("float", "m", "mission goal x, map frame"),
    "goal_y": ("float", "m", "mission goal y, map frame"),
    "path_remaining_m": ("float", "m", "length of the global planner's path from the pose to the goal"),
    "size_growing": ("float", "m", "parameter in force: robot radius inflation"),
    "security_distance": ("float", "m", "parameter in force: security distance"),
    "max_v": ("float", "m/s", "parameter in force: maximum linear speed"),
    "max_w": ("float", "rad/s", "parameter in force: maximum angular speed"),
    "linearity": ("float", "1", "parameter in force: linearity factor (v-w coupling)"),
    "nd_situation": ("str", "", "ND situation at the tick: " + ", ".join(ND_SITUATIONS)),
    "nd_valleys": ("int", "1", "number of passable regions ND saw"),
    "status": ("str", "", "mission status: " + ", ".join(STATUSES)),
    "adequacy": ("str", "", "operator's human adequacy label: " + ", ".join(ADEQUACIES)),
    "event": ("str", "", "events during the tick, ';'-separated, '' if none"),
    "scan_angle_min": ("float", "rad", "angle of beam 0 in the robot frame (constant)"),
    "scan_angle_increment": ("float", "rad", "angle between beams (constant)"),
    "scan_range_max": ("float", "m", "maximum range; a dropout or no return reads as this (constant)"),
}
"""Required non-scan columns, in order. Scan beams follow as ``range_000 ... range_NNN``."""

SCAN_PREFIX = "range_"
TRUTH_PREFIX = "truth_"
_SCAN_RE = re.compile(r"^range_(\d{3})$")

RUNS_COLUMNS: dict[str, tuple[str, str, str]] = {
    "map": ("str", "", "map name (the map file's name field)"),
    "run": ("int", "", "run index on that map, 0..N-1"),
    "run_id": ("str", "", "stem of the raw log file"),
    "seed": ("int", "", "the seed of the whole simulate call"),
    "schedule": ("str", "", "schedule name (random, hand-tuned, static:..., oracle, ...)"),
    "status": ("str", "", "end | fail"),
    "fail_cause": ("str", "", "'' | " + " | ".join(FAIL_CAUSES)),
    "duration_s": ("float", "s", "simulated time until end or fail"),
    "path_length_m": ("float", "m", "distance travelled (ground truth)"),
    "n_rows": ("int", "", "rows in the raw log"),
    "aggressive_pct": ("float", "%", "share of rows labelled aggressive"),
    "shy_pct": ("float", "%", "share of rows labelled shy"),
    "good_pct": ("float", "%", "share of rows labelled good"),
    "n_param_changes": ("int", "", "changes of the parameter set during the run"),
    "min_person_distance_m": ("float", "m", "closest surface-to-surface distance to a person"),
}
"""``runs.csv`` columns (more may follow)."""


def scan_columns(columns: Iterable[str]) -> list[str]:
    """The ``range_NNN`` columns among ``columns``, in beam order."""
    found = [c for c in columns if _SCAN_RE.match(c)]
    return sorted(found, key=lambda c: int(c[len(SCAN_PREFIX):]))


def scan_column_names(n_beams: int) -> list[str]:
    """``["range_000", ..., f"range_{n_beams-1:03d}"]``."""
    return [f"{SCAN_PREFIX}{i:03d}" for i in range(n_beams)]


def truth_columns(columns: Iterable[str]) -> list[str]:
    """The ground-truth columns (``truth_*``)."""
    return [c for c in columns if c.startswith(TRUTH_PREFIX)]


def observable_columns(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` without its ``truth_*`` columns: what features/model/decision code may read."""
    return df.drop(columns=truth_columns(df.columns))


def scan_angles(df: pd.DataFrame) -> np.ndarray:
    """Beam angles in the robot frame, shape ``(n_beams,)``, from the scan constants of row 0."""
    n = len(scan_columns(df.columns))
    a0 = float(df["scan_angle_min"].iloc[0])
    da = float(df["scan_angle_increment"].iloc[0])
    return a0 + da * np.arange(n)


def scan_array(df: pd.DataFrame) -> np.ndarray:
    """The scan as an array, shape ``(T, n_beams)``, float32, metres."""
    return df[scan_columns(df.columns)].to_numpy(dtype=np.float32)


def _fail(where: str, msg: str) -> DataError:
    return DataError(f"{where}: {msg}")


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def parameter_level_problem(col: str, values: np.ndarray) -> str | None:
    """What is wrong with the values of the parameter column ``col`` (NaN: missing, allowed), or
    ``None``: a parameter is only ever set to one of its levels
    (:data:`dbnlab.navigation.params.PARAMETERS`), to within 1e-6."""
    from dbnlab.navigation.params import PARAMETERS

    levels = np.asarray(PARAMETERS[col], dtype=float)
    values = np.asarray(values, dtype=float)
    with np.errstate(invalid="ignore"):  # inf - inf
        dist = np.abs(values[:, None] - levels[None, :]).min(axis=1)
    off = ~np.isnan(values) & ~(dist <= 1e-6)  # inf is never a level; NaN is missing
    if not off.any():
        return None
    i = _first_bad(off)
    return (f"column {col!r}: {values[i]:g} at row {i} is not one of its levels "
            f"{[float(x) for x in levels]} (a parameter is only set to a level of "
            f"dbnlab.navigation.params.PARAMETERS)")


def validate_raw_log(df: pd.DataFrame, where: str = "raw log") -> None:
    """Check that ``df`` follows the raw-log schema; raise :class:`DataError` naming ``where``
    (a file name or run), the column and the first bad row otherwise.

    Checks: every required column present with the right kind; at least one scan column, the
    beams contiguous ``range_000..``; no NaN/inf in any non-truth numeric column; categorical
    values from their sets; ``t`` starting at 0 and increasing by :data:`TICK_S` within each run;
    ranges in ``[0, scan_range_max]``; scan constants constant within a run; parameter columns
    holding their levels only (:func:`parameter_level_problem`; that they stay constant between
    schedule calls is not checked: schedules decide that).
    """
    if not isinstance(df, pd.DataFrame):
        raise _fail(where, f"expected a pandas DataFrame, got {type(df).__name__}")
    if len(df) == 0:
        raise _fail(where, "empty raw log (no rows)")
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise _fail(where, f"missing column(s) {missing}")
    scans = scan_columns(df.columns)
    if not scans:
        raise _fail(where, "no scan columns range_000 ... range_NNN")
    expected = scan_column_names(len(scans))
    if scans != expected:
        bad = next(a for a, b in zip(scans, expected) if a != b)
        raise _fail(where, f"scan columns not contiguous from range_000: found {bad!r}")
    stray = [c for c in df.columns if c.startswith(SCAN_PREFIX) and c not in scans]
    if stray:
        raise _fail(where, f"column {stray[0]!r} looks like a scan column but is not range_NNN")
    for col, (kind, _, _) in COLUMNS.items():
        s = df[col]
        if kind == "str":
            if pd.api.types.is_numeric_dtype(s.dtype):
                raise _fail(where, f"column {col!r} must hold strings, has dtype {s.dtype}")
            na = s.isna().to_numpy()
            if na.any():
                raise _fail(where, f"column {col!r}: missing value at row {_first_bad(na)}")
        else:
            if not pd.api.types.is_numeric_dtype(s.dtype) or pd.api.types.is_bool_dtype(s.dtype):
                raise _fail(where, f"column {col!r} must be numeric, has dtype {s.dtype}")
            arr = s.to_numpy(dtype=float, na_value=np.nan)
            bad = ~np.isfinite(arr)
            if bad.any():
                i = _first_bad(bad)
                raise _fail(where, f"column {col!r}: non-finite value {arr[i]} at row {i}")
            if kind == "int" and (arr != np.round(arr)).any():
                i = _first_bad(arr != np.round(arr))
                raise _fail(where, f"column {col!r}: non-integer value {arr[i]} at row {i}")
    for col, allowed in (("nd_situation", ND_SITUATIONS), ("status", STATUSES), ("adequacy", ADEQUACIES)):
        vals = df[col].astype(str).to_numpy()
        bad = ~np.isin(vals, allowed)
        if bad.any():
            i = _first_bad(bad)
            raise _fail(where, f"column {col!r}: unknown value {vals[i]!r} at row {i}; allowed {list(allowed)}")
    if (df["nd_valleys"].to_numpy(dtype=float) < 0).any():
        i = _first_bad(df["nd_valleys"].to_numpy(dtype=float) < 0)
        raise _fail(where, f"column 'nd_valleys': negative value at row {i}")
    for col in PARAMETER_COLUMNS:
        problem = parameter_level_problem(col, df[col].to_numpy(dtype=float))
        if problem:
            raise _fail(where, problem)
    ranges = df[scans].to_numpy(dtype=float)
    rmax = df["scan_range_max"].to_numpy(dtype=float)
    if (rmax <= 0).any():
        raise _fail(where, f"column 'scan_range_max': non-positive at row {_first_bad(rmax <= 0)}")
    bad_rows = ~np.isfinite(ranges).all(axis=1) | (ranges < 0).any(axis=1) | (ranges > rmax[:, None] + 1e-4).any(axis=1)
    if bad_rows.any():
        i = _first_bad(bad_rows)
        j = int(np.flatnonzero(~np.isfinite(ranges[i]) | (ranges[i] < 0) | (ranges[i] > rmax[i] + 1e-4))[0])
        raise _fail(where, f"column {scans[j]!r}: range {ranges[i, j]} outside [0, {rmax[i]}] at row {i}")
    run = df["run_id"].astype(str).to_numpy()
    t = df["t"].to_numpy(dtype=float)
    starts = np.r_[True, run[1:] != run[:-1]]
    # a run_id must form one contiguous block
    ids = run[starts]
    if len(set(ids.tolist())) != len(ids):
        dup = pd.Series(ids)[pd.Series(ids).duplicated()].iloc[0]
        raise _fail(where, f"column 'run_id': rows of run {dup!r} are not contiguous")
    if (np.abs(t[starts]) > 1e-6).any():
        i = int(np.flatnonzero(starts)[np.flatnonzero(np.abs(t[starts]) > 1e-6)[0]])
        raise _fail(where, f"column 't': run {run[i]!r} starts at t={t[i]} at row {i}, expected 0")
    dt = np.diff(t)
    cont = ~starts[1:]
    bad = cont & (np.abs(dt - TICK_S) > 1e-6)
    if bad.any():
        i = _first_bad(bad) + 1
        raise _fail(where, f"column 't': step {dt[i - 1]:.6g} s at row {i}, expected {TICK_S} s")
    for col in ("scan_angle_min", "scan_angle_increment", "scan_range_max"):
        a = df[col].to_numpy(dtype=float)
        bad = cont & (a[1:] != a[:-1])
        if bad.any():
            raise _fail(where, f"column {col!r}: changes within a run at row {_first_bad(bad) + 1}")


def validate_runs_table(df: pd.DataFrame, where: str = "runs.csv") -> None:
    """Check ``runs.csv``: required columns, status end|fail, fail_cause consistent with status."""
    missing = [c for c in RUNS_COLUMNS if c not in df.columns]
    if missing:
        raise _fail(where, f"missing column(s) {missing}")
    for i, rid in enumerate(df["run_id"].tolist()):
        problem = name_problem(rid)
        if problem is not None:  # it names the run's file raw/<run_id>.parquet
            raise _fail(where, f"column 'run_id': {rid!r} at row {i} {problem}")
    dup = df["run_id"].astype(str).duplicated()
    if dup.any():
        i = _first_bad(dup.to_numpy())
        raise _fail(where, f"column 'run_id': {str(df['run_id'].iloc[i])!r} listed again at row {i}")
    status = df["status"].astype(str).to_numpy()
    bad = ~np.isin(status, ("end", "fail"))
    if bad.any():
        i = _first_bad(bad)
        raise _fail(where, f"column 'status': {status[i]!r} at row {i}, expected end or fail")
    cause = df["fail_cause"].fillna("").astype(str).to_numpy()
    bad = (status == "fail") & ~np.isin(cause, FAIL_CAUSES)
    if bad.any():
        i = _first_bad(bad)
        raise _fail(where, f"column 'fail_cause': {cause[i]!r} at row {i} for a failed run; allowed {list(FAIL_CAUSES)}")




def write_raw_log(df: pd.DataFrame, path: str | os.PathLike) -> None:
    """Validate ``df`` and write it atomically as parquet."""
    path = Path(path)
    validate_raw_log(df, where=str(path))
    atomic_write(path, lambda tmp: df.to_parquet(tmp, index=False))


def read_raw_log(path: str | os.PathLike, *, validate: bool = True) -> pd.DataFrame:
    """Read one raw log (parquet) and validate it (errors name the file)."""
    path = Path(path)
    try:
        df = pd.read_parquet(path)
    except FileNotFoundError:
        raise DataError(f"{path}: no such raw log") from None
    except Exception as err:  # pyarrow raises several types for a corrupt file
        raise DataError(f"{path}: not a readable parquet file ({err})") from None
    if validate:
        validate_raw_log(df, where=str(path))
    return df


def write_runs_table(df: pd.DataFrame, path: str | os.PathLike) -> None:
    """Validate and write ``runs.csv`` atomically."""
    path = Path(path)
    validate_runs_table(df, where=str(path))
    atomic_write(path, lambda tmp: df.to_csv(tmp, index=False))


def read_runs_table(path: str | os.PathLike) -> pd.DataFrame:
    """Read and validate ``runs.csv`` (``fail_cause`` read as "" when empty)."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no runs table")
    try:
        df = pd.read_csv(path, dtype={"fail_cause": str, "map": str, "run_id": str, "schedule": str})
    except (ValueError, UnicodeDecodeError) as err:  # empty, binary or ragged file
        raise DataError(f"{path}: not a readable runs table ({type(err).__name__}: {err})") from None
    validate_runs_table(df, where=str(path))
    df["fail_cause"] = df["fail_cause"].fillna("")
    return df


def check_log_holds_run(log: pd.DataFrame, path: str | os.PathLike, run_id: str) -> pd.DataFrame:
    """``log``, which ``runs.csv`` lists as the run ``run_id`` (read from ``path``): a
    :class:`DataError` naming the file when its ``run_id`` column holds anything else."""
    if len(log) == 0:
        raise _fail(str(path), "empty raw log (no rows)")
    held = sorted(log["run_id"].dropna().astype(str).unique()) if "run_id" in log.columns else []
    if held != [str(run_id)]:
        raise DataError(f"{path}: column 'run_id' holds {held}, expected {str(run_id)!r}")
    return log


def read_raw_dir(folder: str | os.PathLike, *, validate: bool = True) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Read everything ``dbnlab simulate --out folder`` wrote.

    Returns ``(logs, runs)``: all raw logs concatenated in ``runs.csv`` order (runs one after
    another, ``run_id`` separating them) and the runs table. Each log must hold the run
    ``runs.csv`` lists it as.
    """
    folder = Path(folder)
    runs = read_runs_table(folder / "runs.csv")
    frames = []
    for rid in runs["run_id"].astype(str):
        path = folder / "raw" / f"{rid}.parquet"
        frames.append(check_log_holds_run(read_raw_log(path, validate=validate), path, rid))
    if not frames:
        raise DataError(f"{folder / 'runs.csv'}: no runs")
    return pd.concat(frames, ignore_index=True), runs
