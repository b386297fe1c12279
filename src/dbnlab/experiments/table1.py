"""Table 1: well-guessed one-step predictions (%) of the learned DBN against its baselines.

:func:`build_table1` turns a :class:`~dbnlab.experiments.crossval.CVResult` into the table: one
row per target variable in the paper's order, then a ``mean`` row (the mean over variables of the
per-variable accuracies, as the paper's 14.4-point average improvement). Columns:

- ``variable``, ``same_as_before_pct``, ``dbn_pct``, ``improvement`` (DBN minus same-as-before,
  in points) -- the paper's three numbers, rebuilt;
- ``improvement_low`` / ``improvement_high`` and ``<predictor>_low`` / ``<predictor>_high`` --
  95 % percentile-bootstrap intervals over runs (paired for the improvement);
- ``<baseline>_pct`` for every other predictor of the cross-validation;
- ``best_other`` -- the best predictor other than the DBN on that row;
- ``paper_same_as_before_pct``, ``paper_dbn_pct``, ``paper_improvement`` -- the paper's Table 1.

:func:`verdict` states plainly, row by row, where the DBN does not beat same-as-before and where a
baseline beats the DBN.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from dbnlab.experiments.crossval import CVResult, bootstrap_accuracy

PAPER_TABLE1: dict[str, tuple[str, float, float, float]] = {
    "cluttering": ("cluttering", 66.6, 75.9, 9.3),
    "obstacle_angle": ("angle of nearest obstacle", 58.7, 72.8, 14.1),
    "obstacle_distance": ("distance to nearest obstacle", 67.8, 76.3, 8.5),
    "segments": ("number of segments", 58.0, 66.7, 8.7),
    "valleys": ("number of valleys", 59.7, 66.2, 6.5),
    "v": ("v", 55.4, 80.3, 24.9),
    "w": ("omega", 61.9, 81.5, 19.6),
    "dv": ("delta v", 55.6, 81.8, 26.2),
    "dw": ("delta omega", 49.7, 75.5, 25.8),
    "goal_delta": ("delta distance to goal", 64.4, 85.4, 21.0),
    "mission_achieved": ("% mission achieved", 81.3, 89.9, 8.6),
    "mission_status": ("mission status", 84.3, 91.6, 7.3),
    "strategy": ("navigation strategy", 70.2, 83.9, 10.7),
    "adequacy": ("human adequacy", 74.4, 85.3, 10.9),
}
"""The paper's Table 1 (§5.1) by dbnlab variable name: (paper's label, same-as-before, DBN,
improvement), percentages."""

PAPER_MEAN_IMPROVEMENT: float = 14.4
"""The paper's average improvement over same-as-before (points)."""

MEAN_ROW = "mean"

PREDICTOR_LABELS: dict[str, str] = {
    "same_as_before": "same as before",
    "dbn": "DBN (hidden variables, EM)",
    "no_hidden": "DBN without hidden variables",
    "flat_hmm": "flat HMM",
    "classifier": "classifier per variable",
    "history": "boosted trees on recent history",
}


def build_table1(
    cv: CVResult,
    *,
    rng: np.random.Generator,
    n_boot: int = 1000,
    level: float = 0.95,
    paper: Mapping[str, tuple[str, float, float, float]] = PAPER_TABLE1,
    model: str = "dbn",
    reference: str = "same_as_before",
) -> pd.DataFrame:
    """Table 1 from cross-validated counts (see the module docstring for the columns).

    ``model`` and ``reference`` name the predictors compared in ``dbn_pct`` and
    ``same_as_before_pct``. Intervals: ``n_boot`` bootstrap draws of runs from ``rng``; the same
    draws serve every predictor, so intervals of different columns are comparable.
    """
    for name in (model, reference):
        if name not in cv.correct:
            raise KeyError(f"the cross-validation has no predictor {name!r}: {list(cv.correct)}")
    order = [v for v in paper if v in cv.variables] + [v for v in cv.variables if v not in paper]
    cols = [cv.variables.index(v) for v in order]
    counted = cv.counted[:, cols]
    seed = rng.integers(2**63)
    boot: dict[str, dict[str, np.ndarray]] = {}
    for name, correct in cv.correct.items():
        ref = cv.correct[reference][:, cols] if name == model else None
        boot[name] = bootstrap_accuracy(
            correct[:, cols], counted, rng=np.random.default_rng(seed), n_boot=n_boot,
            level=level, reference=ref,
        )
    rows = [*order, MEAN_ROW]
    table = pd.DataFrame({"variable": rows})
    table["same_as_before_pct"] = boot[reference]["point"]
    table["dbn_pct"] = boot[model]["point"]
    table["improvement"] = boot[model]["diff_point"]
    table["improvement_low"] = boot[model]["diff_low"]
    table["improvement_high"] = boot[model]["diff_high"]
    others = [p for p in cv.correct if p not in (model, reference)]
    for name in others:
        table[f"{name}_pct"] = boot[name]["point"]
    for name in [reference, model, *others]:
        table[f"{name}_low"] = boot[name]["low"]
        table[f"{name}_high"] = boot[name]["high"]
    contenders = [reference, *others]
    pcts = np.stack([boot[p]["point"] for p in contenders], axis=1)
    table["best_other"] = [contenders[i] for i in pcts.argmax(axis=1)]
    table["best_other_pct"] = pcts.max(axis=1)
    paper_rows = [paper.get(v) for v in order]
    table["paper_variable"] = [p[0] if p else "" for p in paper_rows] + [MEAN_ROW]
    table["paper_same_as_before_pct"] = [p[1] if p else np.nan for p in paper_rows] + [
        float(np.mean([p[1] for p in paper.values()]))
    ]
    table["paper_dbn_pct"] = [p[2] if p else np.nan for p in paper_rows] + [
        float(np.mean([p[2] for p in paper.values()]))
    ]
    table["paper_improvement"] = [p[3] if p else np.nan for p in paper_rows] + [
        PAPER_MEAN_IMPROVEMENT
    ]
    return table


def change_table(cv: CVResult, *, paper: Mapping[str, Any] = PAPER_TABLE1) -> pd.DataFrame:
    """Beyond Table 1: how each predictor does where persistence cannot.

    One row per variable (the paper's order) plus ``mean``: ``changed_pct`` (share of scored
    steps whose value differs from the step before), ``<predictor>_change_pct`` (accuracy on
    those steps; same-as-before is 0 there by construction) and, for the predictors that give
    distributions, ``<predictor>_nats`` (mean negative log-probability of the actual value per
    step, lower is better).
    """
    order = [v for v in paper if v in cv.variables] + [v for v in cv.variables if v not in paper]
    change = cv.change_accuracy().loc[order]
    loss = cv.log_loss().loc[order] if cv.log_prob else pd.DataFrame(index=order)
    table = pd.DataFrame({"variable": order})
    table["changed_pct"] = change["changed_pct"].to_numpy()
    for p in cv.correct:
        table[f"{p}_change_pct"] = change[p].to_numpy()
    for p in loss.columns:
        table[f"{p}_nats"] = loss[p].to_numpy()
    mean = {"variable": MEAN_ROW, **{c: float(table[c].mean()) for c in table.columns[1:]}}
    return pd.concat([table, pd.DataFrame([mean])], ignore_index=True)


def verdict(table: pd.DataFrame, *, model_label: str = "the DBN",
            changes: pd.DataFrame | None = None) -> list[str]:
    """Plain statements about the table: the mean against the paper, every variable where the
    DBN does not beat same-as-before, and every variable where a baseline beats the DBN; with
    ``changes`` (:func:`change_table`), how often values change and who predicts the changes."""
    lines = []
    mean = table.loc[table["variable"] == MEAN_ROW].iloc[0]
    lines.append(
        f"Mean improvement of {model_label} over same-as-before: {mean['improvement']:+.1f} points "
        f"(95 % interval {mean['improvement_low']:+.1f} to {mean['improvement_high']:+.1f}); "
        f"the paper: {PAPER_MEAN_IMPROVEMENT:+.1f}."
    )
    body = table.loc[table["variable"] != MEAN_ROW]
    worse = [f"{r['variable']} ({r['improvement']:+.2f})" for _, r in body.iterrows()
             if r["improvement"] <= 0]
    if worse:
        lines.append(f"{model_label} does not beat same-as-before on: {', '.join(worse)}.")
        lines.extend(_headroom(table, body.loc[body["improvement"] <= 0], model_label))
    else:
        lines.append(f"{model_label} beats same-as-before on all {len(body)} variables.")
    unclear = body.loc[(body["improvement"] > 0) & (body["improvement_low"] <= 0), "variable"].tolist()
    if unclear:
        lines.append(
            "Improvement whose 95 % interval includes zero: " + ", ".join(unclear) + "."
        )
    beaten = table.loc[table["best_other_pct"] > table["dbn_pct"]]
    for _, row in beaten.iterrows():
        lines.append(
            f"On {row['variable']}, {PREDICTOR_LABELS.get(row['best_other'], row['best_other'])} "
            f"beats {model_label}: {row['best_other_pct']:.2f} % against {row['dbn_pct']:.2f} %."
        )
    if beaten.empty:
        lines.append(f"No baseline beats {model_label} on any variable.")
    if changes is not None:
        last = changes.loc[changes["variable"] == MEAN_ROW].iloc[0]
        parts = [f"{PREDICTOR_LABELS.get(c[:-11], c[:-11])} {last[c]:.1f} %"
                 for c in changes.columns if c.endswith("_change_pct")
                 and not c.startswith("same_as_before")]
        lines.append(
            f"Values change at {last['changed_pct']:.1f} % of the steps (mean over variables); "
            f"on those steps same-as-before is always wrong, and the others are right: "
            + ", ".join(parts) + "."
        )
        nats = {c[:-5]: last[c] for c in changes.columns if c.endswith("_nats")}
        if nats:
            best = min(nats, key=nats.get)
            lines.append(
                "Mean negative log-probability of the value that came (nats per step, lower is "
                "better): " + ", ".join(f"{PREDICTOR_LABELS.get(p, p)} {v:.3f}" for p, v in nats.items())
                + f"; best: {PREDICTOR_LABELS.get(best, best)}."
            )
    return lines


def _headroom(table: pd.DataFrame, rows: pd.DataFrame, model_label: str) -> list[str]:
    """For each row where the model does not beat same-as-before: whether any other predictor
    does (the data allow a better forecast than the model makes) or none (no predictor in the
    table forecasts a change of that variable better than persistence)."""
    others = [p for p in predictor_columns(table) if p not in ("same_as_before", "dbn")]
    if not others:
        return []
    lines = []
    for _, r in rows.iterrows():
        pcts = {p: float(r[f"{p}_pct"]) for p in others}
        best = max(pcts, key=pcts.get)
        label = PREDICTOR_LABELS.get(best, best)
        if pcts[best] > r["same_as_before_pct"]:
            lines.append(
                f"On {r['variable']}, {label} beats same-as-before ({pcts[best]:.2f} % against "
                f"{r['same_as_before_pct']:.2f} %): the data allow a better forecast than "
                f"{model_label} makes."
            )
        else:
            lines.append(
                f"On {r['variable']}, no predictor beats same-as-before (the best other one, "
                f"{label}: {pcts[best]:.2f} % against {r['same_as_before_pct']:.2f} %)."
            )
    return lines


def predictor_columns(table: pd.DataFrame) -> list[str]:
    """Predictor names present in the table, reference and model first."""
    names = ["same_as_before", "dbn"]
    for c in table.columns:
        if c.endswith("_pct") and not c.startswith(("paper_", "best_other")):
            name = c[: -len("_pct")]
            if name not in names:
                names.append(name)
    return names


def plot_table1(table: pd.DataFrame, *, predictors: Sequence[str] | None = None) -> Any:
    """A bar chart of Table 1: accuracy per variable and predictor with 95 % intervals, the
    paper's same-as-before and DBN as markers. Returns the matplotlib figure."""
    import matplotlib.pyplot as plt

    predictors = list(predictors or predictor_columns(table))
    n_rows, n_pred = len(table), len(predictors)
    fig, ax = plt.subplots(figsize=(max(8.0, 0.85 * n_rows + 2), 4.8))
    x = np.arange(n_rows)
    width = 0.8 / n_pred
    colours = plt.get_cmap("tab10")
    for k, p in enumerate(predictors):
        pct = table[f"{p}_pct"].to_numpy(dtype=float)
        err = np.vstack([pct - table[f"{p}_low"].to_numpy(float), table[f"{p}_high"].to_numpy(float) - pct])
        ax.bar(x - 0.4 + width * (k + 0.5), pct, width, yerr=np.clip(err, 0, None), capsize=2,
               color=colours(k), label=PREDICTOR_LABELS.get(p, p))
    ax.scatter(x, table["paper_dbn_pct"], marker="*", s=70, color="black", zorder=5,
               label="paper: DBN")
    ax.scatter(x, table["paper_same_as_before_pct"], marker="_", s=160, color="black", zorder=5,
               label="paper: same as before")
    ax.set_xticks(x, table["variable"], rotation=40, ha="right")
    ax.set_ylabel("well-guessed one-step predictions (%)")
    low = float(np.nanmin(table[[f"{p}_pct" for p in predictors]].to_numpy(float)))
    ax.set_ylim(max(0.0, low - 15), 100)
    ax.legend(fontsize=8, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.32), frameon=False)
    ax.set_title("Table 1: one-step prediction, cross-validated over runs")
    fig.tight_layout()
    return fig


def metrics(table: pd.DataFrame, cv: CVResult, changes: pd.DataFrame | None = None) -> dict[str, Any]:
    """The numbers notebook 05 reports: per-variable accuracies of every predictor, the mean
    improvement beside the paper's, where baselines win, fold counts and timings."""
    body = table.loc[table["variable"] != MEAN_ROW]
    mean = table.loc[table["variable"] == MEAN_ROW].iloc[0]
    out: dict[str, Any] = {
        "mean_improvement": float(mean["improvement"]),
        "mean_improvement_low": float(mean["improvement_low"]),
        "mean_improvement_high": float(mean["improvement_high"]),
        "paper_mean_improvement": PAPER_MEAN_IMPROVEMENT,
        "mean_dbn_pct": float(mean["dbn_pct"]),
        "mean_same_as_before_pct": float(mean["same_as_before_pct"]),
        "dbn_beats_same_as_before_on": int((body["improvement"] > 0).sum()),
        "n_variables": int(len(body)),
        "n_runs": int(len(cv.runs)),
        "n_folds": int(cv.fold.max() + 1),
        "scored_steps": int(cv.counted.sum(axis=0).max()),
        "baselines_beating_dbn": {
            r["variable"]: r["best_other"] for _, r in table.iterrows()
            if r["best_other_pct"] > r["dbn_pct"]
        },
        "seconds_per_fold": {p: float(np.mean(s)) for p, s in cv.seconds.items()},
    }
    for p in predictor_columns(table):
        out[f"{p}_pct"] = {r["variable"]: float(r[f"{p}_pct"]) for _, r in table.iterrows()}
    out["improvement"] = {r["variable"]: float(r["improvement"]) for _, r in body.iterrows()}
    if changes is not None:
        last = changes.loc[changes["variable"] == MEAN_ROW].iloc[0]
        out["mean_changed_pct"] = float(last["changed_pct"])
        out["mean_change_accuracy_pct"] = {
            c[: -len("_change_pct")]: float(last[c]) for c in changes.columns
            if c.endswith("_change_pct")
        }
        out["mean_nats_per_step"] = {
            c[: -len("_nats")]: float(last[c]) for c in changes.columns if c.endswith("_nats")
        }
    return out
