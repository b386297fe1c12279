"""Is the model's risk right? Its projected failure beside the measured failure (§4.2).

Algorithm 4 weighs each candidate by projecting belief particles with the candidate *held* until
they die. A static sweep of the simulator (every parameter set held for whole navigations,
``docs/sweep.csv``) measures exactly what that projection forecasts. :func:`static_calibration`
projects the model's initial belief (nothing observed yet: the start of a navigation) under every
static set of a sweep and puts the projected failure probability beside the measured failure
rate of the same set; :func:`calibration_summary` gives the rank correlation (does the model
order the sets by risk?) and the mean levels (is the risk at the right level?);
:func:`reliability` pools the sets in bins of projected risk, each with a Wilson interval on the
measured rate; :func:`decision_calibration` does the same for the decisions of DDN navigations
(the chosen set's projected failure beside how the navigations ended).
:func:`measured_utility` and :func:`objective_optimum` ask the same sweep what the efficient
objective itself prefers at a discount, with no model involved.

A model can rank the sets well and still be far off in level: it then knows which sets are
riskier but weighs a fixed amount of risk against a fixed gain in time wrongly.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from dbnlab.errors import DataError, ParameterError

SWEEP_COLUMNS = ("runs", "success_pct")
"""Columns a sweep table needs besides one column per controllable parameter."""

LEVEL_TOLERANCE = 1e-6
"""How close (absolute) a sweep's parameter value must be to a model state's value."""


def _check_sweep(sweep: pd.DataFrame, controls: tuple[str, ...], source: str) -> pd.DataFrame:
    if not isinstance(sweep, pd.DataFrame):
        raise DataError(f"{source}: a sweep must be a data frame, got {type(sweep).__name__}")
    missing = [c for c in (*controls, *SWEEP_COLUMNS) if c not in sweep.columns]
    if missing:
        raise DataError(f"{source}: missing column(s) {missing}; a sweep needs one column per "
                        f"parameter {list(controls)} and {list(SWEEP_COLUMNS)}")
    if sweep.empty:
        raise DataError(f"{source}: the sweep has no rows")
    for col in (*controls, *SWEEP_COLUMNS):
        values = pd.to_numeric(sweep[col], errors="coerce")
        bad = np.flatnonzero(~np.isfinite(values.to_numpy(float)))
        if bad.size:
            raise DataError(f"{source}: column {col!r} is not a finite number in row(s) "
                            f"{bad[:5].tolist()} (value {str(sweep[col].iloc[bad[0]])!r})")
    runs = sweep["runs"].to_numpy(float)
    succ = sweep["success_pct"].to_numpy(float)
    bad = np.flatnonzero((runs < 1) | (runs != np.round(runs)) | (succ < 0) | (succ > 100))
    if bad.size:
        raise DataError(f"{source}: row {int(bad[0])} has runs={float(runs[bad[0]])!r}, "
                        f"success_pct={float(succ[bad[0]])!r}; runs must be a whole number >= 1 and "
                        "success_pct within [0, 100]")
    return sweep


def static_calibration(
    model: Any,
    sweep: pd.DataFrame,
    *,
    rng: np.random.Generator,
    n_particles: int = 400,
    behavior: str = "efficient",
    settings: Mapping[str, Any] | None = None,
    source: str = "sweep",
) -> pd.DataFrame:
    """One row per sweep row: the parameter values, ``runs``, ``measured_fail_pct`` (100 minus
    the sweep's success) and, from the model's initial belief projected with the set held,
    ``projected_fail_pct`` (particles that died in failure), ``projected_unfinished_pct``
    (particles that did not reach the end: failed or still going at the horizon),
    ``projected_steps`` and ``confidence``, and ``candidate`` (the model's candidate index).

    ``settings`` are :class:`dbnlab.decision.controller.DecisionSettings` fields (horizon,
    belief size, discount); ``n_particles`` overrides theirs, and the sets are held for the
    whole projection whatever their ``hold_steps``. A sweep value that is not one of
    the model's levels of that parameter, a missing column or a non-number is a
    :class:`DataError` naming ``source``, the column and the row."""
    from dbnlab.decision.controller import DecisionSettings, control_values, initial_belief

    if int(n_particles) < 1:
        raise ParameterError(f"n_particles must be >= 1, got {n_particles}")
    # every set held for the whole projection (Algorithm 4), as the sweep held it
    s = DecisionSettings.from_mapping({**dict(settings or {}), "n_particles": int(n_particles),
                                       "hold_steps": None})
    maker = s.decision_maker(model, behavior, use_confidence=model.confidence_counts_ is not None)
    controls = tuple(maker.controls)
    values = control_values(model, controls)
    sweep = _check_sweep(sweep, controls, source)
    states = np.empty((len(sweep), len(controls)), dtype=np.int64)
    for j, c in enumerate(controls):
        levels = values[c]
        x = sweep[c].to_numpy(float)
        near = np.abs(x[:, None] - levels[None, :])
        states[:, j] = near.argmin(axis=1)
        off = np.flatnonzero(near.min(axis=1) > LEVEL_TOLERANCE)
        if off.size:
            raise DataError(f"{source}: row {int(off[0])} has {c}={float(x[off[0]])!r}, which is not one of "
                            f"the model's levels {levels.tolist()}")
    found = [maker.candidate_index(row) for row in states]
    if None in found:
        k = found.index(None)
        raise DataError(f"{source}: row {k} is not a candidate of the model "
                        f"({ {c: float(values[c][i]) for c, i in zip(controls, states[k])} })")
    index = np.asarray(found, dtype=np.int64)
    # the start of a navigation: the model's initial slice with nothing observed
    r_belief, r_decide = rng.spawn(2)
    particles, weights = initial_belief(model, s.n_belief, rng=r_belief)
    proj = maker.decide(particles, weights=weights, rng=r_decide).projection
    out = sweep[list(controls)].astype(float).reset_index(drop=True)
    out["runs"] = sweep["runs"].to_numpy(int)
    out["measured_fail_pct"] = 100.0 - sweep["success_pct"].to_numpy(float)
    out["projected_fail_pct"] = 100.0 * proj.p_fail[index]
    out["projected_unfinished_pct"] = 100.0 * (1.0 - proj.p_end[index])
    out["projected_steps"] = proj.mean_steps[index]
    out["projected_utility"] = proj.utility[index]
    out["confidence"] = proj.confidence[index]
    out["candidate"] = index
    return out


def measured_utility(sweep: pd.DataFrame, discount: float, *, step_s: float | None = None,
                     time_column: str = "mean_time_s") -> np.ndarray:
    """``(len(sweep),)`` the efficient objective of each static set as the simulator measured
    it: the success rate times ``discount`` to the power of the mean time of its successful
    navigations in model steps (``step_s`` each, default the log's tick), 0 for a set that never
    succeeded. (The mean of ``discount ** T`` over the successes, by Jensen's inequality, is a
    little higher than this.)"""
    from dbnlab.rawlog import TICK_S

    if not 0.0 < float(discount) <= 1.0:
        raise ParameterError(f"discount must be in (0, 1], got {discount}")
    step = TICK_S if step_s is None else float(step_s)
    if time_column not in sweep.columns or "success_pct" not in sweep.columns:
        raise DataError(f"the sweep needs columns 'success_pct' and {time_column!r}; it has {list(sweep.columns)}")
    succ = sweep["success_pct"].to_numpy(float) / 100.0
    t = sweep[time_column].to_numpy(float)
    with np.errstate(invalid="ignore"):
        u = succ * float(discount) ** (np.where(np.isfinite(t), t, 0.0) / step)
    return np.where((succ > 0) & np.isfinite(t), u, 0.0)


def preferred_set(frame: pd.DataFrame, *, start: Mapping[str, float] | None = None,
                  column: str = "projected_utility") -> pd.Series:
    """The row of highest ``column`` (the model's choice from a navigation's start, for the
    projected utility), ties broken as the decision layer breaks them
    (:func:`dbnlab.decision.ddn.choose`): the fewest parameters changed from ``start`` (the set
    in force), then the first row. Only exact ties count: the sets differ in parameters the
    model gives no effect, and their projections are the same numbers."""
    if frame.empty:
        raise DataError("no sets to choose from")
    u = frame[column].to_numpy(float)
    top = np.flatnonzero(u == np.nanmax(u))
    if start:
        changed = np.zeros(top.size, dtype=np.int64)
        for k, v in start.items():
            if k in frame.columns:
                changed += np.abs(frame[k].to_numpy(float)[top] - float(v)) > LEVEL_TOLERANCE
        top = top[changed == changed.min()]
    return frame.iloc[int(top[0])]


def objective_optimum(sweep: pd.DataFrame, discounts, *, controls: Sequence[str],
                      step_s: float | None = None) -> pd.DataFrame:
    """For each discount, the static set the efficient objective prefers by the simulator's own
    measurements (:func:`measured_utility`): its parameters (``controls``: the sweep's
    parameter columns, e.g. :data:`dbnlab.navigation.params.PARAMETER_NAMES`),
    ``success_pct``, ``mean_time_s`` and ``utility``. What
    the objective asks for, whatever a model forecasts: a discount at which a set that often
    fails is preferred asks for speed at that risk."""
    cols = tuple(controls)
    missing = [c for c in cols if c not in sweep.columns]
    if missing:
        raise DataError(f"the sweep has no column(s) {missing}")
    rows = []
    for g in discounts:
        u = measured_utility(sweep, g, step_s=step_s)
        k = int(np.argmax(u))
        r = sweep.iloc[k]
        rows.append({"discount": float(g), **{c: float(r[c]) for c in cols},
                     "success_pct": float(r["success_pct"]), "mean_time_s": float(r["mean_time_s"]),
                     "utility": float(u[k])})
    return pd.DataFrame(rows)


def _rows_of(frame: pd.DataFrame, params: Mapping[str, float]) -> pd.DataFrame:
    """The rows of ``frame`` with these parameter values (parameters it has no column for are
    ignored)."""
    hit = np.ones(len(frame), dtype=bool)
    for k, v in params.items():
        if k in frame.columns:
            hit &= np.abs(frame[k].to_numpy(float) - float(v)) <= LEVEL_TOLERANCE
    return frame[hit]


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    if a.size < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    ra = pd.Series(a).rank().to_numpy()
    rb = pd.Series(b).rank().to_numpy()
    return float(np.corrcoef(ra, rb)[0, 1])


def calibration_summary(frame: pd.DataFrame, *, named: Mapping[str, Mapping[str, float]] | None = None,
                        projected: str = "projected_fail_pct") -> dict[str, Any]:
    """``n_sets``, ``spearman`` (rank correlation of ``projected`` with the measured failure
    rate over the sets), ``mean_projected_pct`` and ``mean_measured_pct`` (run-weighted), and for
    each ``named`` parameter set (``{name: {parameter: value}}``, e.g. hand-tuned) its row's
    projected and measured failure."""
    runs = frame["runs"].to_numpy(float)
    pr = frame[projected].to_numpy(float)
    me = frame["measured_fail_pct"].to_numpy(float)
    out: dict[str, Any] = {
        "n_sets": int(len(frame)),
        "spearman": _spearman(pr, me),
        "mean_projected_pct": float(np.average(pr, weights=runs)),
        "mean_measured_pct": float(np.average(me, weights=runs)),
    }
    for name, params in (named or {}).items():
        rows = _rows_of(frame, params)
        out[name] = None if rows.empty else {
            "projected_pct": float(rows[projected].iloc[0]),
            "measured_pct": float(rows["measured_fail_pct"].iloc[0]),
            "runs": int(rows["runs"].iloc[0]),
        }
    return out


def reliability(frame: pd.DataFrame, *, bins: int = 6, projected: str = "projected_fail_pct") -> pd.DataFrame:
    """The sets pooled in ``bins`` bins of equal count by projected failure: per bin ``sets``,
    ``runs``, ``projected_pct`` (run-weighted mean), ``measured_pct`` (failed runs over runs) and
    its Wilson 95 % interval ``measured_lo`` / ``measured_hi``."""
    from dbnlab.decision.behaviors import wilson_interval

    if int(bins) < 1:
        raise ParameterError(f"bins must be >= 1, got {bins}")
    f = frame.sort_values(projected, kind="stable").reset_index(drop=True)
    groups = np.array_split(np.arange(len(f)), min(int(bins), len(f)))
    rows = []
    for g in groups:
        part = f.iloc[g]
        runs = part["runs"].to_numpy(float)
        fails = int(np.round((runs * part["measured_fail_pct"].to_numpy(float) / 100.0).sum()))
        n = int(runs.sum())
        lo, hi = wilson_interval(fails, n)
        rows.append({"sets": len(part), "runs": n,
                     "projected_pct": float(np.average(part[projected].to_numpy(float), weights=runs)),
                     "measured_pct": 100.0 * fails / n, "measured_lo": lo, "measured_hi": hi})
    return pd.DataFrame(rows)


def decision_calibration(decisions: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    """Per behaviour of DDN navigations: ``navigations``, ``first_projected_fail_pct`` (the
    chosen set's projected failure at the first decision, mean over navigations),
    ``mean_projected_fail_pct`` (over all decisions) and ``measured_fail_pct`` (navigations that
    did not end in success). ``decisions``: one row per decision with ``behavior``, ``run_id``,
    ``t`` and ``p_fail``; ``runs``: one row per navigation with ``behavior``, ``run_id`` and
    ``status``."""
    for name, frame, cols in (("decisions", decisions, ("behavior", "run_id", "t", "p_fail")),
                              ("runs", runs, ("behavior", "run_id", "status"))):
        missing = [c for c in cols if c not in frame.columns]
        if missing:
            raise DataError(f"{name}: missing column(s) {missing}")
    d = decisions.sort_values(["behavior", "run_id", "t"], kind="stable")
    per_nav = d.groupby(["behavior", "run_id"], sort=False).agg(
        first=("p_fail", "first"), mean=("p_fail", "mean")).reset_index()
    ended = runs[["behavior", "run_id", "status"]]
    per_nav = per_nav.merge(ended, on=["behavior", "run_id"], how="left", validate="one_to_one")
    if per_nav["status"].isna().any():
        k = per_nav.loc[per_nav["status"].isna(), ["behavior", "run_id"]].iloc[0].tolist()
        raise DataError(f"decisions of navigation {k} have no row in runs")
    per_nav["failed"] = per_nav["status"] != "end"
    out = per_nav.groupby("behavior", sort=False).agg(
        navigations=("run_id", "size"), first_projected_fail_pct=("first", "mean"),
        mean_projected_fail_pct=("mean", "mean"), measured_fail_pct=("failed", "mean")).reset_index()
    for c in ("first_projected_fail_pct", "mean_projected_fail_pct", "measured_fail_pct"):
        out[c] = 100.0 * out[c]
    return out


def plot_calibration(frame: pd.DataFrame, *, bins: int = 6, named: Mapping[str, Mapping[str, float]] | None = None,
                     decisions: pd.DataFrame | None = None) -> Any:
    """Left: every static set's projected failure against its measured failure (jittered), the
    bins of :func:`reliability` with their Wilson intervals and the diagonal (a calibrated model
    lies on it), the ``named`` sets marked. Right (with ``decisions``, the table of
    :func:`decision_calibration`): each behaviour's projected failure at its first decision
    against the share of its navigations that failed."""
    import matplotlib.pyplot as plt

    ncols = 1 if decisions is None else 2
    fig, axes = plt.subplots(1, ncols, figsize=(6.2 * ncols, 5.0), squeeze=False)
    ax = axes[0, 0]
    jitter = np.random.default_rng(0).uniform(-1.5, 1.5, len(frame))  # display only
    ax.scatter(frame["projected_fail_pct"], frame["measured_fail_pct"] + jitter, s=8, alpha=0.25,
               color="tab:gray", label=f"static sets ({len(frame)})")
    rel = reliability(frame, bins=bins)
    err = np.vstack([rel["measured_pct"] - rel["measured_lo"], rel["measured_hi"] - rel["measured_pct"]])
    ax.errorbar(rel["projected_pct"], rel["measured_pct"], yerr=np.clip(err, 0, None), fmt="o-",
                color="tab:red", capsize=4, label="bins (Wilson 95 %)")
    for i, (name, params) in enumerate((named or {}).items()):
        rows = _rows_of(frame, params)
        if not rows.empty:
            row = rows.iloc[0]
            ax.plot(row["projected_fail_pct"], row["measured_fail_pct"], marker="*", ms=14, ls="none",
                    color=f"C{i}", label=name)
    ax.plot([0, 100], [0, 100], "k--", lw=1, label="calibrated")
    ax.set_xlim(0, 100)
    ax.set_ylim(-4, 104)
    ax.set_xlabel("projected failure from the start, set held (%)")
    ax.set_ylabel("measured failure in the sweep (%)")
    ax.set_title("static sets: the model's risk against the simulator's")
    ax.legend(fontsize=8, loc="upper left")
    if decisions is not None:
        ax = axes[0, 1]
        x = np.arange(len(decisions))
        ax.bar(x - 0.2, decisions["first_projected_fail_pct"], width=0.4, color="tab:orange",
               label="projected at the first decision")
        ax.bar(x + 0.2, decisions["measured_fail_pct"], width=0.4, color="tab:red", label="navigations that failed")
        ax.set_xticks(x, decisions["behavior"], rotation=20)
        ax.set_ylabel("failure (%)")
        ax.set_ylim(0, 100)
        ax.set_title("DDN navigations: projected against measured failure")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
