"""What the hidden variables discovered: Viterbi trajectories and profiles of hidden states.

The learned model *explains* a run by its most probable hidden trajectory (``model.viterbi``,
paper §2.1). This module turns that into things a reader can name:

- :func:`hidden_state_profiles` -- for every state of every hidden variable, how often the
  Viterbi path is in it, the observed values it makes likely (the values whose frequency at the
  steps in that state most exceeds their overall frequency: ``P(value | state)`` and the lift
  ``P(value | state) / P(value)``), and the zones of the map where it occurs;
- :func:`plot_viterbi_timeline` -- one run's hidden trajectory over its timeline, with the zones
  and a few observed variables beneath;
- :func:`zones_for` -- the ground-truth zone under the robot at every row of the dataset, read
  from the raw logs' ``truth_zone`` column. It serves this analysis only; no model reads it.

And for raw logs the model has never seen (``dbnlab explain``, notebook 05's unseen maps):
:func:`observe_logs` turns them into the model's discrete rows through the features' online path
and the model's own discretisers; :func:`explain` gives, at every step, the Viterbi and smoothed
hidden states and each variable's one-step prediction scored against what came and against
same-as-before (:class:`Explanation`); :func:`prediction_timelines` puts the predictions on a
run's recording.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dbnlab.errors import DataError, InputError
from dbnlab.experiments.crossval import mean_over_variables, observed_frame, pooled_pct
from dbnlab.model.data import RUN_COLUMN
from dbnlab.model.dbn import DBN

ZONE_COLUMN = "truth_zone"


def zones_for(data: pd.DataFrame, raw_dir: str | os.PathLike) -> pd.Series:
    """The raw logs' ``truth_zone`` at every row of ``data`` (aligned on ``run`` and ``t``).

    ``raw_dir``: a folder written by ``dbnlab simulate`` (``raw/<run>.parquet``) or a folder of
    ``<run>.parquet`` files. Rows whose tick is not in the raw log get NA. Needs the dataset's
    ``t`` column.
    """
    if "t" not in data.columns:
        raise DataError("aligning zones with the dataset needs its 't' column")
    folder = _log_folder(raw_dir)
    out = pd.Series(pd.NA, index=data.index, dtype=object, name=ZONE_COLUMN)
    for run, rows in data.groupby(RUN_COLUMN, sort=False).groups.items():
        path = folder / f"{run}.parquet"
        if not path.is_file():
            continue
        raw = pd.read_parquet(path, columns=["t", ZONE_COLUMN])
        ticks = dict(zip(np.round(raw["t"].to_numpy(float) * 1000).astype(np.int64),
                         raw[ZONE_COLUMN].astype(object)))
        keys = np.round(data.loc[rows, "t"].to_numpy(float) * 1000).astype(np.int64)
        out.loc[rows] = [ticks.get(int(k), pd.NA) for k in keys]
    return out


def _log_folder(raw_dir: str | os.PathLike) -> Path:
    root = Path(raw_dir)
    return root / "raw" if (root / "raw").is_dir() else root


def viterbi_codes(model: DBN, path: pd.DataFrame) -> dict[str, np.ndarray]:
    """``{hidden name: int (T,)}`` state indices of a ``model.viterbi`` frame (-1 if missing)."""
    out = {}
    for h in model.hidden:
        cat = pd.Categorical(path[h].astype(object), categories=list(model.states(h)))
        out[h] = np.asarray(cat.codes, dtype=np.int64)
    return out


def hidden_state_profiles(
    model: DBN,
    data: pd.DataFrame,
    path: pd.DataFrame,
    *,
    zones: pd.Series | None = None,
    variables: Sequence[str] | None = None,
    top: int = 4,
    min_lift: float = 1.25,
    min_share: float = 0.2,
) -> pd.DataFrame:
    """One row per (hidden variable, state) of the Viterbi path ``path`` over ``data``.

    Columns: ``hidden, state, steps, share_pct``, ``likely`` (up to ``top`` observed values with
    the largest lift >= ``min_lift`` among those seen at >= ``min_share`` of the state's steps,
    as ``"var=value p% xlift"``; a k-means state with the interval it stands for, as
    ``obstacle_distance=q0 (< 0.958 m)``, when the model carries its discretisers), ``zones``
    (the zone shares at the steps in that state, largest first) and ``zone_<name>_pct`` per zone
    when ``zones`` is given. ``variables``: the observed variables to profile (default: the
    non-root ones).
    """
    from dbnlab.features.discretise import Discretisers

    try:  # the labels are a reading aid: without usable discretisers the states keep their names
        discretisers = Discretisers.of_model(model)
    except InputError:
        discretisers = None
    frame = observed_frame(model, data)
    if len(path) != len(frame):
        raise DataError(f"the Viterbi path has {len(path)} rows, the data {len(frame)}")
    codes = viterbi_codes(model, path)
    roots = set(model.roots)
    variables = list(variables or [v for v in model.observed if v not in roots])
    obs = {v: frame[v].astype(object).to_numpy() for v in variables}
    zone_values = None if zones is None else zones.astype(object).to_numpy()
    zone_names = [] if zone_values is None else sorted(
        {z for z in zone_values if isinstance(z, str) and z}
    )
    rows = []
    for h, hc in codes.items():
        for k, state in enumerate(model.states(h)):
            mask = hc == k
            n = int(mask.sum())
            row: dict[str, Any] = {"hidden": h, "state": state, "steps": n,
                                   "share_pct": 100.0 * n / max(len(hc), 1)}
            found = []
            if n:
                for v in variables:
                    values = obs[v]
                    known = pd.notna(values)
                    overall = pd.Series(values[known]).value_counts(normalize=True)
                    sel = mask & known
                    if not sel.any():
                        continue
                    here = pd.Series(values[sel]).value_counts(normalize=True)
                    lift = (here / overall.loc[here.index])[here >= min_share]
                    if lift.empty:
                        continue
                    best = lift.idxmax()
                    if lift[best] >= min_lift:
                        shown = discretisers[v].label(str(best)) if discretisers and v in discretisers else best
                        found.append((float(lift[best]), f"{v}={shown} {100 * here[best]:.0f}% x{lift[best]:.1f}"))
            found.sort(key=lambda x: -x[0])
            row["likely"] = "; ".join(s for _, s in found[:top])
            if zone_values is not None:
                zs = pd.Series(zone_values[mask]).dropna()
                zs = zs[zs.astype(str) != ""]
                shares = zs.value_counts(normalize=True)
                row["zones"] = ", ".join(f"{z} {100 * p:.0f}%" for z, p in shares.items())
                for z in zone_names:
                    row[f"zone_{z}_pct"] = 100.0 * float(shares.get(z, 0.0))
            rows.append(row)
    return pd.DataFrame(rows)


def plot_viterbi_timeline(
    model: DBN,
    run_data: pd.DataFrame,
    run_path: pd.DataFrame,
    *,
    zones: pd.Series | None = None,
    variables: Sequence[str] = ("v", "obstacle_distance", "strategy", "adequacy"),
    title: str | None = None,
) -> Any:
    """One run: its Viterbi hidden trajectory (one band per hidden variable, a colour per
    state), the zones (when given) and a few observed variables, over time (s, from the ``t``
    column, else 0.4 s per step). Returns the matplotlib figure."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    variables = [v for v in variables if v in run_data.columns]
    times = (run_data["t"].to_numpy(float) if "t" in run_data.columns
             else 0.4 * np.arange(len(run_data)))
    codes = viterbi_codes(model, run_path)
    bands: list[tuple[str, np.ndarray, list[str]]] = []
    for h, c in codes.items():
        bands.append((h, c, list(model.states(h))))
    if zones is not None:
        z = zones.astype(object).fillna("").to_numpy()
        names = sorted({s for s in z if s})
        lookup = {s: i for i, s in enumerate(names)}
        bands.append(("zone (truth)", np.array([lookup.get(s, -1) for s in z]), names))
    for v in variables:
        states = list(model.states(v))
        cat = pd.Categorical(run_data[v].astype(object), categories=states)
        bands.append((v, np.asarray(cat.codes, dtype=np.int64), states))
    fig, axes = plt.subplots(len(bands), 1, figsize=(10, 0.75 * len(bands) + 1.2), sharex=True,
                             squeeze=False)
    edges = np.concatenate([times, [times[-1] + (times[-1] - times[-2] if len(times) > 1 else 0.4)]])
    for ax, (label, c, states) in zip(axes[:, 0], bands):
        base = plt.get_cmap("tab10" if len(states) <= 10 else "tab20")
        cmap = ListedColormap([base(i % base.N) for i in range(max(len(states), 1))])
        masked = np.ma.masked_less(c.astype(float), 0)
        ax.pcolormesh(edges, [0, 1], masked[None, :], cmap=cmap, vmin=-0.5,
                      vmax=len(states) - 0.5, shading="flat")
        ax.set_yticks([])
        ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize=8)
        present = sorted({int(i) for i in c if i >= 0})
        handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(i)) for i in present]
        ax.legend(handles, [states[i] for i in present], loc="center left",
                  bbox_to_anchor=(1.0, 0.5), fontsize=6, ncol=min(len(present), 6) or 1,
                  frameon=False)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title or "Viterbi hidden trajectory")
    fig.tight_layout()
    return fig


def viterbi_timelines(model: DBN, path: pd.DataFrame, run_data: pd.DataFrame) -> dict[str, pd.Series]:
    """Extra timelines of one run for its recording, indexed by simulated time (s, the ``t``
    column, else 0.4 s per step): ``"viterbi/<hidden>"`` the state index at every step (a
    scalar series) and ``"viterbi/<hidden>/state"`` the state name at every change (text)."""
    codes = viterbi_codes(model, path)
    times = (run_data["t"].to_numpy(float) if "t" in run_data.columns
             else 0.4 * np.arange(len(run_data)))
    out: dict[str, pd.Series] = {}
    for h, c in codes.items():
        out[f"viterbi/{h}"] = pd.Series(c.astype(float), index=times)
        change = np.concatenate([[True], c[1:] != c[:-1]])
        names = np.asarray(model.states(h), dtype=object)[c[change]]
        out[f"viterbi/{h}/state"] = pd.Series([f"{h} -> {n}" for n in names], index=times[change])
    return out


def record_viterbi(
    model: DBN,
    run_data: pd.DataFrame,
    run_path: pd.DataFrame,
    *,
    run: Any,
    raw_dir: str | os.PathLike,
    reports_dir: str | os.PathLike,
    maps_dir: str | os.PathLike | None = None,
) -> Path | None:
    """Write the rerun recording of ``run`` with its Viterbi hidden trajectory as extra
    timelines, to ``<reports_dir>/runs/<run>-viterbi.rrd``, through the navigation recording
    hook (``dbnlab.navigation.record_run(log, world, path, extra=...)``).

    The raw log is read from ``raw_dir`` (a ``dbnlab simulate`` folder: ``runs.csv`` and
    ``raw/<run>.parquet``) and the map named in ``runs.csv`` from ``maps_dir`` (default: the
    project's ``data/maps``, searched recursively for ``<name>.json``). Returns the path, or
    ``None`` when the hook, the raw log or the map is not available.
    """
    try:
        from dbnlab.navigation import record_run
    except ImportError:
        return None
    root = Path(raw_dir)
    folder = _log_folder(root)
    log_path = folder / f"{run}.parquet"
    runs_csv = next((p for p in (root / "runs.csv", folder / "runs.csv") if p.is_file()), None)
    if not log_path.is_file() or runs_csv is None:
        return None
    log = pd.read_parquet(log_path)
    runs = pd.read_csv(runs_csv, dtype=str)
    id_col = "run_id" if "run_id" in runs.columns else "run"
    match = runs.loc[runs[id_col] == str(run)]
    if match.empty or "map" not in runs.columns:
        return None
    world = _find_map(str(match["map"].iloc[0]), maps_dir)
    if world is None:
        return None
    if "t" not in run_data.columns:
        return None  # without the dataset's times the path cannot be put on the log's clock
    extra = viterbi_timelines(model, run_path, run_data)
    out = Path(reports_dir) / "runs" / f"{run}-viterbi.rrd"
    out.parent.mkdir(parents=True, exist_ok=True)
    record_run(log, world, out, extra=extra)
    return out


def _find_map(name: str, maps_dir: str | os.PathLike | None) -> Any:
    from dbnlab.navigation import load_map

    candidate = Path(name)
    if candidate.is_file():
        return load_map(candidate)
    from dbnlab.features.dataset import default_maps_dir

    root = Path(maps_dir) if maps_dir is not None else default_maps_dir()
    stem = candidate.stem
    for p in sorted(root.rglob("*.json")) if root.is_dir() else []:
        if p.stem == stem:
            return load_map(p)
    return None


# --------------------------------------------------------------------- explaining new logs
@dataclasses.dataclass
class Explanation:
    """What a learned model says of some runs (:func:`explain`).

    ``steps``: one row per step (the data's index): ``run``, ``t`` when the data has it, the
    observed values; per hidden variable ``h``: ``viterbi_<h>`` (the most probable joint hidden
    trajectory), ``smoothed_<h>`` and ``smoothed_<h>_p`` (the most probable state given the whole
    run, and its probability); per target variable ``v`` (observed, not a root):
    ``predicted_<v>`` and ``predicted_<v>_p`` (the argmax of the one-step-ahead distribution given
    the rows before and the roots at that step, and its probability) and ``hit_<v>`` (1 right,
    0 wrong, empty where the step is not scored: a run's first step or a missing value); with a
    ``mission_status`` variable that has a ``fail`` state, ``p_fail`` (the one-step-ahead
    probability of failing at that step).
    ``summary``: one row per target variable and a ``mean`` row: ``scored`` steps,
    ``dbn_pct`` and ``same_as_before_pct`` accuracies, ``improvement`` (points).
    ``path``: the Viterbi frame; ``log_likelihood``: of the observed values, summed over runs.
    """

    steps: pd.DataFrame
    summary: pd.DataFrame
    path: pd.DataFrame
    log_likelihood: float

    @property
    def log_likelihood_per_step(self) -> float:
        return self.log_likelihood / max(len(self.steps), 1)


def observe_logs(model: DBN, logs: Sequence[pd.DataFrame], *,
                 sources: Sequence[str] | None = None) -> tuple[pd.DataFrame, pd.Series | None]:
    """``(data, zones)``: the discrete rows of raw logs (one run each, the raw-log schema) through
    the features' online path with the model's discretisers (``model.metadata["discretisers"]``),
    with ``run`` (the log's ``run_id``) and ``t`` columns; ``zones`` the logs' ground-truth
    ``truth_zone`` aligned with them, or ``None`` when no log carries it. ``sources``: a name
    per log (its file) that the features' errors about it start with."""
    from dbnlab.features.dataset import OnlineObserver
    from dbnlab.features.discretise import Discretisers

    discretisers = Discretisers.of_model(model)
    frames, zones = [], []
    for k, log in enumerate(logs):
        where = f"raw log {k}" if sources is None else str(sources[k])
        if len(log) == 0:
            raise DataError(f"{where}: empty raw log (no rows)")
        try:
            rows = OnlineObserver(discretisers).update(log)
        except DataError as err:
            raise DataError(f"{where}: {err}") from None
        rows[RUN_COLUMN] = str(log["run_id"].iloc[0]) if "run_id" in log.columns else f"run{k}"
        rows["t"] = log["t"].to_numpy(float)
        frames.append(rows)
        zones.append(pd.Series(log[ZONE_COLUMN].to_numpy(object) if ZONE_COLUMN in log.columns
                               else np.full(len(log), None, dtype=object)))
    if not frames:
        raise DataError("no raw logs to explain")
    ids = [str(f[RUN_COLUMN].iloc[0]) for f in frames]
    dup = sorted({r for r in ids if ids.count(r) > 1})
    if dup:
        raise DataError(f"raw logs share the run_id {dup[0]!r}: every log must be one run of its own")
    data = pd.concat(frames, ignore_index=True)
    zone = pd.concat(zones, ignore_index=True)
    return data, (zone if zone.notna().any() else None)


def explain(model: DBN, data: pd.DataFrame) -> Explanation:
    """Explain and predict ``data`` (discrete rows: a ``run`` column and the model's observed
    variables, state names as in the dataset) with ``model``: Viterbi and smoothed hidden
    states, one-step-ahead predictions scored against what happened and against
    same-as-before, and the log-likelihood (see :class:`Explanation`). Every run is processed
    at once by exact inference."""
    from dbnlab.experiments.crossval import target_variables
    from dbnlab.model.data import MISSING, encode, previous_codes

    frame = observed_frame(model, data)
    if len(frame) == 0:
        raise DataError("nothing to explain: the data has no rows")
    enc = encode(model, frame)
    path = model.viterbi(frame)
    smoothed = model.smooth(frame)
    dist = model.predict_next(frame)
    ll = float(model.log_likelihood(frame))
    targets = list(target_variables(model))
    cols: dict[str, Any] = {}
    if RUN_COLUMN in data.columns:
        cols[RUN_COLUMN] = data[RUN_COLUMN].to_numpy()
    if "t" in data.columns:
        cols["t"] = data["t"].to_numpy(float)
    for v in model.observed:
        cols[v] = frame[v].to_numpy()
    for h in model.hidden:
        states = np.asarray(model.states(h), dtype=object)
        cols[f"viterbi_{h}"] = path[h].to_numpy()
        marg = np.asarray(smoothed[h])
        best = marg.argmax(axis=1)
        cols[f"smoothed_{h}"] = states[best]
        cols[f"smoothed_{h}_p"] = marg[np.arange(len(best)), best]
    actual = enc.values[:, [model.index(v) for v in targets]]
    predicted = np.stack([np.asarray(dist[v]).argmax(axis=1) for v in targets], axis=1)
    # scored as in Table 1 (crossval.score_predictions): a known value, not a run's first step
    scored = actual != MISSING
    scored[enc.starts] = False
    hit_dbn = scored & (predicted == actual)
    hit_sab = scored & (previous_codes(enc.values, enc.starts)[:, [model.index(v) for v in targets]] == actual)
    for j, v in enumerate(targets):
        d = np.asarray(dist[v])
        states = np.asarray(model.states(v), dtype=object)
        cols[f"predicted_{v}"] = states[predicted[:, j]]
        cols[f"predicted_{v}_p"] = d[np.arange(len(d)), predicted[:, j]]
        hit = pd.array(hit_dbn[:, j].astype(int), dtype="Int64")
        hit[~scored[:, j]] = pd.NA
        cols[f"hit_{v}"] = hit
    if "mission_status" in targets and "fail" in model.states("mission_status"):
        cols["p_fail"] = np.asarray(dist["mission_status"])[:, model.states("mission_status").index("fail")]
    steps = pd.DataFrame(cols, index=data.index)
    n = scored.sum(axis=0)
    dbn_pct, sab_pct = pooled_pct(hit_dbn.sum(axis=0), n), pooled_pct(hit_sab.sum(axis=0), n)
    summary = pd.DataFrame({"variable": [*targets, "mean"], "scored": [*n, int(n.sum())],
                            "dbn_pct": [*dbn_pct, float(mean_over_variables(dbn_pct))],
                            "same_as_before_pct": [*sab_pct, float(mean_over_variables(sab_pct))]})
    summary["improvement"] = summary["dbn_pct"] - summary["same_as_before_pct"]
    return Explanation(steps=steps, summary=summary, path=path, log_likelihood=ll)


def prediction_timelines(explanation: Explanation, run: Any) -> dict[str, pd.Series]:
    """Extra recording timelines of one run of ``explanation``, indexed by its ``t``: the
    one-step failure probability (``predict/p_fail``, when there is one) and, per target
    variable, whether its prediction was right (``predict/hit/<variable>``: 1 or 0)."""
    steps = explanation.steps
    rows = steps[steps[RUN_COLUMN] == run] if RUN_COLUMN in steps.columns else steps
    times = rows["t"].to_numpy(float) if "t" in rows.columns else 0.4 * np.arange(len(rows))
    out: dict[str, pd.Series] = {}
    if "p_fail" in rows.columns:
        out["predict/p_fail"] = pd.Series(rows["p_fail"].to_numpy(float), index=times)
    for c in rows.columns:
        if c.startswith("hit_"):
            known = rows[c].notna().to_numpy()
            out[f"predict/hit/{c[4:]}"] = pd.Series(rows[c].to_numpy(float, na_value=np.nan)[known],
                                                     index=times[known])
    return out
