"""Raw logs -> the discrete navigation dataset (+ discretisers and data card), and the online path.

:func:`build_dataset` reads a folder written by ``dbnlab simulate`` (``runs.csv`` and
``raw/<run_id>.parquet``, schema ``docs/raw-log.md``), computes the features of every run
(:mod:`dbnlab.features.extract`), fits one discretiser per variable on these runs (or applies
given ones), and writes into ``out_dir``:

- ``navigation.parquet``: the dataset -- a ``run`` column and one column per observed variable
  (:data:`dbnlab.features.variables.OBSERVED`), ordered categoricals of state names, NA where
  missing, runs one after another in ``runs.csv`` order;
- ``features.parquet``: the continuous features behind it (``run``, ``t``, the 19 variables);
- ``discretisers.json``: :class:`~dbnlab.features.discretise.Discretisers` (with the window);
- ``datacard.json`` and ``datacard.md``: rows, runs, per-variable value counts and missing
  values, and how much of the joint observation space the data covers.

Runs with fewer than :data:`MIN_RUN_ROWS` rows (no transition to learn from) are left out and
listed in the data card; runs shorter than the feature window are kept (expanding windows, see
:mod:`dbnlab.features.extract`) and counted. The five files are built in a staging folder beside
``out_dir`` and moved in together at the end (:func:`dbnlab.stages.staged_output`): an error or
an interrupt leaves the previous dataset untouched; the same inputs and seed give byte-identical
files.

The online path, for the decision layer: :func:`online_observations` (or the incremental
:class:`OnlineObserver`) turns the raw-log rows of one run so far into its discrete observation
rows, with the same columns and values as the dataset.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dbnlab.errors import DataError
from dbnlab.features import variables as V
from dbnlab.features.discretise import Discretisers
from dbnlab.features.extract import (
    CATEGORICAL_FEATURES,
    WINDOW,
    compute_features,
    mission_achieved,
    tick_columns,
    window_columns,
)
from dbnlab.rawlog import (
    TICK_S,
    check_log_holds_run,
    observable_columns,
    read_raw_log,
    read_runs_table,
)
from dbnlab.stages import staged_output

MIN_RUN_ROWS: int = 2
"""Runs with fewer rows are left out of the dataset (listed in the data card)."""

PAPER_OBSERVATION_SPACE: float = 15e9
"""The paper's size of the joint observation space (§2.2)."""

DATASET_FILE = "navigation.parquet"
FEATURES_FILE = "features.parquet"
DISCRETISERS_FILE = "discretisers.json"
DATACARD_FILE = "datacard.json"


@dataclasses.dataclass
class Dataset:
    """What :func:`build_dataset` produced: the frames, the discretisers, the card, the paths."""

    data: pd.DataFrame
    features: pd.DataFrame
    discretisers: Discretisers
    card: dict[str, Any]
    paths: dict[str, Path]




def read_dataset(folder: str | os.PathLike) -> tuple[pd.DataFrame, Discretisers]:
    """Read ``navigation.parquet`` and ``discretisers.json`` from a :func:`build_dataset` folder."""
    folder = Path(folder)
    path = folder / DATASET_FILE
    if not path.exists():
        raise DataError(f"{path}: no navigation dataset (run `dbnlab dataset`)")
    try:
        data = pd.read_parquet(path)
    except Exception as err:  # pyarrow raises several types for a corrupt file
        raise DataError(f"{path}: not a readable parquet file ({err})") from None
    return data, Discretisers.load(folder / DISCRETISERS_FILE)


def load_features(raw_dir: str | os.PathLike, *, window: int = WINDOW, progress: bool = True,
                  n_jobs: int = 1) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Features of every run of a ``dbnlab simulate`` folder, in ``runs.csv`` order.

    ``n_jobs``: worker processes over the runs (-1: all cores); the features do not depend on
    it. Returns ``(features, runs)`` (the runs table as read)."""
    from dbnlab.parallel import parallel_map

    raw_dir = Path(raw_dir)
    if not raw_dir.is_dir():
        what = "is a file" if raw_dir.exists() else "no such folder"
        raise DataError(f"{raw_dir}: {what}; expected a `dbnlab simulate` folder (runs.csv and raw/), "
                        "so no runs table")
    runs = read_runs_table(raw_dir / "runs.csv")
    if len(runs) == 0:
        raise DataError(f"{raw_dir / 'runs.csv'}: no runs")
    tasks = [(str(raw_dir / "raw" / f"{rid}.parquet"), rid, int(window)) for rid in runs["run_id"].astype(str)]
    frames = parallel_map(_run_features, tasks, n_jobs=n_jobs, desc="features", progress=progress)
    return pd.concat(frames, ignore_index=True), runs


def _run_features(task: tuple[str, str, int]) -> pd.DataFrame:
    """The features of one raw log (``(path, run_id, window)``), checked to hold that run."""
    path, rid, window = task
    raw = check_log_holds_run(read_raw_log(Path(path), validate=False), path, rid)
    return compute_features(observable_columns(raw), window=window, where=path)


def _card(data: pd.DataFrame, discretisers: Discretisers, runs: pd.DataFrame, dropped: list[dict],
          *, seed: int, source: str, fitted: bool) -> dict[str, Any]:
    lengths = data.groupby("run", sort=False).size()
    card_vars: dict[str, Any] = {}
    for name in V.OBSERVED:
        col = data[name]
        d = discretisers[name]
        counts = col.value_counts(sort=False, dropna=True).reindex(list(d.states), fill_value=0)
        entry: dict[str, Any] = {
            "group": V.BY_NAME[name].group,
            "kind": d.kind,
            "states": list(d.states),
            "counts": {str(k): int(v) for k, v in counts.items()},
            "missing": int(col.isna().sum()),
        }
        if d.centers is not None:
            entry["centers"] = [round(float(c), 6) for c in d.centers]
            entry["boundaries"] = [round(float(b), 6) for b in d.boundaries]
        card_vars[name] = entry
    space = math.prod(len(discretisers[n].states) for n in V.OBSERVED)
    complete = data[list(V.OBSERVED)].dropna()
    codes = np.column_stack([complete[n].cat.codes.to_numpy() for n in V.OBSERVED]) if len(complete) else np.zeros((0, 19))
    distinct = int(len(np.unique(codes, axis=0))) if len(codes) else 0
    no_params = [n for n in V.OBSERVED if n not in V.PARAMETERS]
    distinct_np = int(len(np.unique(codes[:, len(V.PARAMETERS):], axis=0))) if len(codes) else 0
    space_np = math.prod(len(discretisers[n].states) for n in no_params)
    card: dict[str, Any] = {
        "format": "dbnlab-datacard/1",
        "source": source,
        "seed": seed,
        "discretisers": "fitted on these runs" if fitted else "given",
        "window_ticks": discretisers.window,
        "window_s": discretisers.window * TICK_S,
        "rows": int(len(data)),
        "runs": int(lengths.size),
        "rows_per_run": {"min": int(lengths.min()), "median": float(lengths.median()),
                         "max": int(lengths.max())},
        "runs_shorter_than_window": int((lengths < discretisers.window).sum()),
        "dropped_runs": dropped,
        "complete_rows": int(len(complete)),
        "observation_space": space,
        "distinct_observations": distinct,
        "coverage": distinct / space,
        "observation_space_without_parameters": space_np,
        "distinct_without_parameters": distinct_np,
        "coverage_without_parameters": distinct_np / space_np,
        "paper_observation_space": PAPER_OBSERVATION_SPACE,
        "variables": card_vars,
    }
    for col in ("map", "status", "schedule"):
        if col in runs.columns:
            kept = runs[runs["run_id"].astype(str).isin(set(lengths.index))]
            card[f"runs_by_{col}"] = {str(k): int(v) for k, v in kept[col].astype(str).value_counts().sort_index().items()}
    return card


def datacard_markdown(card: Mapping[str, Any]) -> str:
    """The data card as Markdown."""
    lines = [
        "# Navigation dataset: data card",
        "",
        f"- source: `{card['source']}`, seed {card['seed']}, discretisers {card['discretisers']}",
        f"- rows: {card['rows']}, runs: {card['runs']} (rows per run: min {card['rows_per_run']['min']}, "
        f"median {card['rows_per_run']['median']:g}, max {card['rows_per_run']['max']})",
        f"- feature window: {card['window_ticks']} ticks ({card['window_s']:g} s), causal; "
        f"runs shorter than a window: {card['runs_shorter_than_window']}; "
        f"runs left out (< {MIN_RUN_ROWS} rows): {len(card['dropped_runs'])}",
        f"- joint observation space: {card['observation_space']:.3g} combinations "
        f"(the paper: {card['paper_observation_space']:.3g}); distinct observations seen: "
        f"{card['distinct_observations']} of {card['complete_rows']} complete rows "
        f"(coverage {card['coverage']:.3g})",
        f"- without the parameters: {card['observation_space_without_parameters']:.3g} combinations, "
        f"{card['distinct_without_parameters']} seen (coverage {card['coverage_without_parameters']:.3g})",
    ]
    for key in ("runs_by_map", "runs_by_status"):
        if key in card:
            lines.append(f"- {key.replace('_', ' ')}: " + ", ".join(f"{k}: {v}" for k, v in card[key].items()))
    lines += ["", "| variable | set | kind | states | counts | missing |", "|---|---|---|---|---|---|"]
    for name, e in card["variables"].items():
        counts = ", ".join(f"{s}: {c}" for s, c in e["counts"].items())
        lines.append(f"| {name} | {e['group']} | {e['kind']} | {len(e['states'])} | {counts} | {e['missing']} |")
    return "\n".join(lines) + "\n"


def build_dataset(
    raw_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    seed: int,
    window: int = WINDOW,
    discretisers: Discretisers | Mapping[str, Any] | str | None = None,
    progress: bool = True,
    n_jobs: int = 1,
) -> Dataset:
    """Build the discrete navigation dataset of the runs in ``raw_dir`` into ``out_dir``
    (see the module docstring).

    ``seed`` seeds the k-means fits. With ``discretisers`` (e.g. a model's
    ``metadata["discretisers"]``) they are applied instead of fitted -- for held-out runs -- and
    their window is used. ``n_jobs``: worker processes for the features of the runs
    (:func:`load_features`); the dataset does not depend on it.
    """
    raw_dir, out_dir = Path(raw_dir), Path(out_dir)
    given = None
    if discretisers is not None:
        given = discretisers if isinstance(discretisers, Discretisers) else Discretisers.from_json(discretisers)
        window = given.window
    features, runs = load_features(raw_dir, window=window, progress=progress, n_jobs=n_jobs)
    lengths = features.groupby("run", sort=False).size()
    short = lengths[lengths < MIN_RUN_ROWS]
    dropped = [{"run": str(r), "rows": int(n), "reason": f"fewer than {MIN_RUN_ROWS} rows"} for r, n in short.items()]
    if len(short):
        features = features[~features["run"].isin(set(short.index))].reset_index(drop=True)
    if len(features) == 0:
        raise DataError(f"{raw_dir}: no run with at least {MIN_RUN_ROWS} rows")
    ds = given if given is not None else Discretisers.fit(features, seed=seed, window=window)
    data = ds.transform(features)
    card = _card(data, ds, runs, dropped, seed=seed, source=raw_dir.name, fitted=given is None)
    paths = {
        "dataset": out_dir / DATASET_FILE,
        "features": out_dir / FEATURES_FILE,
        "discretisers": out_dir / DISCRETISERS_FILE,
        "datacard": out_dir / DATACARD_FILE,
        "datacard_md": out_dir / "datacard.md",
    }
    # All five files are written into a sibling staging folder and moved in together at the end:
    # an error or an interrupt leaves the previous dataset of out_dir as it was.
    with staged_output(out_dir) as staging:
        data.to_parquet(staging / DATASET_FILE, index=False)
        features.to_parquet(staging / FEATURES_FILE, index=False)
        _write_text(staging / DISCRETISERS_FILE, ds.to_json() + "\n")
        _write_text(staging / DATACARD_FILE, json.dumps(card, indent=1) + "\n")
        _write_text(staging / "datacard.md", datacard_markdown(card))
    return Dataset(data, features, ds, card, paths)


def _write_text(path: Path, text: str) -> None:
    path.write_text(text, encoding="utf-8")


# ---------------------------------------------------------------------------------- online
def _as_discretisers(discretisers: Any) -> Discretisers:
    if isinstance(discretisers, Discretisers):
        return discretisers
    return Discretisers.from_json(discretisers)


def _empty(ds: Discretisers) -> pd.DataFrame:
    out = pd.DataFrame({"run": pd.Series([], dtype=object)})
    for name, d in ds.items():
        out[name] = pd.Categorical([], categories=list(d.states), ordered=True)
    return out


class OnlineObserver:
    """Incremental :func:`online_observations` for one run.

    Each :meth:`update` takes the run's raw-log rows so far -- all of them, or only the trailing
    ones (a schedule with ``log_rows = k``), as long as they reach back to the last row already
    seen -- computes the per-tick scan features of the new rows only, and returns the discrete
    observation rows of the whole run so far (same columns as the dataset; index = the log's
    when it holds the whole run, else 0..n-1). A log of another run, or a whole log starting
    at t = 0 with fewer rows than already seen, starts afresh. ``mission_achieved`` is measured
    from the first row seen.
    """

    def __init__(self, discretisers: Discretisers | Mapping[str, Any] | str) -> None:
        self.discretisers = _as_discretisers(discretisers)
        self.reset()

    def reset(self) -> None:
        self._ticks: dict[str, np.ndarray] | None = None  # the last rows' tick features (a window's worth)
        self._path = np.empty(0)  # path_remaining_m of every row so far (mission_achieved)
        self._run: str | None = None
        self._t_last: float = -np.inf
        self._codes: np.ndarray | None = None  # (rows so far, variables) state indices

    def update(self, log_so_far: pd.DataFrame) -> pd.DataFrame:
        n = self.advance(log_so_far)
        return self.frame(index=log_so_far.index if len(log_so_far) == n else None)

    def advance(self, log_so_far: pd.DataFrame) -> int:
        """Take in the new rows of ``log_so_far`` (as :meth:`update`) and return the number of
        discrete rows of the run so far; :meth:`frame` gives them."""
        if not isinstance(log_so_far, pd.DataFrame):
            raise DataError(f"online observations: expected a DataFrame, got {type(log_so_far).__name__}")
        if len(log_so_far) == 0:
            return 0 if self._codes is None else len(self._codes)
        if "run_id" not in log_so_far.columns or "t" not in log_so_far.columns:
            raise DataError("online observations: log_so_far needs the raw-log columns 'run_id' and 't'")
        if log_so_far["run_id"].nunique(dropna=False) > 1:
            raise DataError("online observations: log_so_far holds several runs; pass one run's rows")
        run = str(log_so_far["run_id"].iloc[0])
        t = log_so_far["t"].to_numpy(dtype=float)
        restart = (self._ticks is None or run != self._run
                   or (abs(t[0]) < 1e-6 and len(log_so_far) < len(self._path)))
        if restart:
            self.reset()
        elif t[0] > self._t_last + TICK_S + 1e-6:
            raise DataError(
                f"online log of run {run!r}: starts at {t[0]:.6g} s, after the last row seen "
                f"({self._t_last:.6g} s); pass rows that reach back to it"
            )
        is_new = t > self._t_last + 1e-6
        if is_new.any():
            first_new = int(np.argmax(is_new))
            rows = log_so_far.iloc[first_new:] if is_new[first_new:].all() else log_so_far[is_new]
            new = tick_columns(observable_columns(rows), where=f"online log of run {run!r}")
            if self._ticks is not None and abs(float(new["t"][0]) - self._t_last - TICK_S) > 1e-6:
                raise DataError(
                    f"online log of run {run!r}: step from {self._t_last:.6g} s to "
                    f"{float(new['t'][0]):.6g} s; expected {TICK_S} s ticks"
                )
            self._discretise_new(new)
            self._run, self._t_last = run, float(new["t"][-1])
        return len(self._codes)

    def _discretise_new(self, new_ticks: dict[str, np.ndarray]) -> None:
        ds = self.discretisers
        done = 0 if self._codes is None else len(self._codes)
        # windows are causal: a new row needs the window - 1 rows before it, and the first of
        # those its own previous row (the changes dv, dw, goal_delta): the last window rows
        # seen are kept; only mission_achieved reaches back to the start of the run, and it is
        # computed over the whole run's remaining path. The arithmetic is the batch path's
        # (window_columns); the categorical features are codes into their states throughout.
        ticks = (new_ticks if self._ticks is None
                 else {k: np.concatenate([self._ticks[k], v]) for k, v in new_ticks.items()})
        before = len(ticks["t"]) - len(new_ticks["t"])
        feats = {k: v[before:] for k, v in window_columns(ticks, window=ds.window).items()}
        path = np.concatenate([self._path, new_ticks["path_remaining_m"]])
        feats["mission_achieved"] = mission_achieved(path, np.zeros(len(path), dtype=np.int64))[done:]
        new = np.column_stack([self._state_codes(name, feats[name]) if name in CATEGORICAL_FEATURES
                               else ds[name].codes(feats[name]) for name in ds])
        self._codes = new if self._codes is None else np.concatenate([self._codes, new])
        self._path = path
        self._ticks = {k: v[-ds.window:] for k, v in ticks.items()}

    def _state_codes(self, name: str, codes: np.ndarray) -> np.ndarray:
        """The discretiser's state indices of a categorical feature given as codes into the
        feature's states (``V.BY_NAME[name].states``; -1: missing)."""
        d = self.discretisers[name]
        states = V.BY_NAME[name].states
        if tuple(d.states) == tuple(states):
            return codes
        return d.codes(pd.Categorical.from_codes(codes, categories=list(states)))

    def codes(self, start: int = 0) -> np.ndarray:
        """int ``(rows, variables)``: the discrete rows of the run from row ``start`` on as
        state indices of the discretisers (-1: missing), one column per discretiser in their
        order -- :meth:`frame` without the table around it (read-only)."""
        if self._codes is None:
            return np.empty((0, len(self.discretisers)), dtype=np.int64)
        view = self._codes[int(start):]
        view.flags.writeable = False
        return view

    def frame(self, start: int = 0, *, index: pd.Index | None = None) -> pd.DataFrame:
        """The discrete rows of the run from row ``start`` on (``index``: theirs, default
        ``start, start + 1, ...``)."""
        if self._codes is None:
            return _empty(self.discretisers)
        codes = self._codes[int(start):]
        cols: dict[str, Any] = {"run": np.full(len(codes), self._run, dtype=object)}
        for k, name in enumerate(self.discretisers):
            cols[name] = pd.Categorical.from_codes(codes[:, k], dtype=self.discretisers[name].dtype)
        if index is None:
            index = pd.RangeIndex(int(start), int(start) + len(codes))
        return pd.DataFrame(cols, index=index)


def online_observations(log_so_far: pd.DataFrame, discretisers: Discretisers | Mapping[str, Any] | str,
                        *, observer: OnlineObserver | None = None) -> pd.DataFrame:
    """The discrete observation rows of one run so far (columns ``run`` + the 19 variables,
    values as in the dataset), from its raw-log rows so far (truth columns are dropped).

    Windows are causal, so row k is the same whether computed now or from the whole run.
    ``discretisers``: fitted :class:`Discretisers` or ``model.metadata["discretisers"]``. Pass an
    :class:`OnlineObserver` (built once per run) to reuse the per-tick scan features of earlier
    calls; without one the whole log is processed (about 0.4 ms per row; with one, about 5 ms an
    update once a second, ``benchmarks/online.py``).
    """
    if observer is None:
        observer = OnlineObserver(discretisers)
    return observer.update(log_so_far)


# ---------------------------------------------------------------------------------- training runs
def default_maps_dir() -> Path:
    """The project's committed maps, ``<project>/data/maps`` (``train/`` and ``test/``)."""
    from dbnlab.paths import PROJECT_DIR

    return PROJECT_DIR / "data" / "maps"


def simulate_training_runs(
    maps: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    n_runs: int,
    seed: int,
    min_rows: int = 0,
    max_maps: int | None = None,
    n_jobs: int = 1,
    max_rounds: int = 3,
    progress: bool = True,
) -> pd.DataFrame:
    """The raw training data: random-schedule navigations on the maps of ``maps`` (a folder),
    written by :func:`dbnlab.navigation.sim.simulate_many` into ``out_dir`` (``runs.csv`` and
    ``raw/``); returns the runs table.

    ``n_runs`` in total, spread evenly over the first ``max_maps`` maps (all by default). When
    the logs hold fewer than ``min_rows`` rows, the runs per map are raised in proportion and
    everything is simulated again (at most ``max_rounds`` times), so the result depends only on
    the arguments. Earlier ``runs.csv`` and ``raw/`` in ``out_dir`` are replaced.
    """
    import shutil

    from dbnlab.errors import ParameterError
    from dbnlab.navigation.sim import simulate_many
    from dbnlab.navigation.world import map_files

    files = map_files(maps)
    if max_maps is not None:
        files = files[: int(max_maps)]
    if n_runs < 1:
        raise ParameterError(f"n_runs must be >= 1, got {n_runs}")
    out_dir = Path(out_dir)
    per_map = max(1, math.ceil(n_runs / len(files)))
    runs = pd.DataFrame()
    for _ in range(max_rounds):
        shutil.rmtree(out_dir / "raw", ignore_errors=True)
        (out_dir / "runs.csv").unlink(missing_ok=True)
        runs, _ = simulate_many(files, per_map, "random", seed, n_jobs=n_jobs, out=out_dir, progress=progress)
        rows = int(runs["n_rows"].sum())
        if rows >= min_rows:
            break
        per_map = math.ceil(per_map * 1.1 * min_rows / max(rows, 1))
    return runs
