# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% tags=["parameters"]
profile = "paper"
seed = 2024
reports_dir = "reports"
data_dir = "data"
n_jobs = 1
maps_dir = None  # None: the project's data/maps (the behaviours run on test/, best-static is tuned on train/)
model_path = None  # None: data_dir/models/navigation.dbn (notebook 04)
navigations = 30  # at least this many navigations per behaviour, spread evenly over the test maps
static_navigations = None  # random, hand-tuned, best-static (a simulation each, no decisions): at least this many (None: navigations)
max_maps = None  # use only the first max_maps test maps (None: all)
behaviors = None  # None: all of dbnlab.decision.behaviors.BEHAVIORS
settings = {}  # dbnlab.decision.controller.DecisionSettings fields (n_belief, n_particles, horizon, ...)
best_static_runs = 1  # runs per train map and combination in the best-static search
search_best_static = False  # without a committed sweep table (docs/sweep*.csv): search all 576 static sets on the train maps (long) or leave best-static out
max_time_s = None  # cap on every navigation (None: the map's time limit)
reuse = True  # read the results of an identical earlier run from data_dir/table2 instead of running again

# %% [markdown]
# # 06 — Table 2: the learned model as a dynamic decision network (paper §4, §5.2)
#
# The learned DBN becomes a dynamic decision network (DDN): the five controller parameters (the
# model's roots) are controllable, rewards sit on the mission status and the operator's human
# adequacy. Every second, the controller updates its belief (a particle filter over all the
# model's variables, fed by the raw log through the features' online path), resamples it,
# projects the particles under each of the 576 parameter combinations (the candidates) until
# they die (mission end or fail) or a horizon (here 250 steps, 100 s), and chooses by expected
# discounted utility inside the most confident class (§4.3: confidence is how often the learning
# data visited the transitions a candidate's particles go through), avoiding failure first when
# no class is confident enough.
#
# The behaviours (Table 2's columns, here its rows):
#
# - `random`: the training schedule (a uniform set every U(2, 10) s); `hand-tuned`: the
#   simulator's hand-tuned set, held; `best-static`: the best set held, found by the static sweep
#   of the **train** maps (highest success, then shortest time);
# - `efficient`: reward +1 on reaching the goal, discounted by `discount` (here 0.975) per
#   0.4-s step, so a quicker success is worth more;
# - `friendly`: +1 on success, +1 per step labelled `good`, −1 per step labelled `aggressive`;
# - `mixed`: +10^6 once on success (not discounted), +1 per step `good`, −1 per step
#   `aggressive` or `shy`: success first, comfort among the candidates that equal it;
# - `efficient-no-confidence`: efficient choosing by utility alone (the ablation of §4.3).
#
# The DDN behaviours start from the hand-tuned set. They run on the **test maps**, never used
# for training or for choosing the structure; each map and run index has the same world
# (people, noise, operator) for every behaviour. One caveat on the discount: efficient had been
# run on these maps with another discount (0.97) before 0.975 was chosen (`docs/findings.md`,
# *The discount*), so the test maps are not unseen for it. The three behaviours that do not decide
# cost a simulation each, so they run more navigations (`static_navigations`): their first runs
# on each map are the worlds the model's behaviours meet, the others new ones, and their
# intervals are tighter.

# %%
import json
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np
from IPython.display import Image, display

from dbnlab.decision.behaviors import PAPER_TABLE2, paired_comparison, run_behaviors
from dbnlab.decision.plots import plot_table2
from dbnlab.features.dataset import default_maps_dir
from dbnlab.paths import project_path
from dbnlab.report import save_figure, write_metrics, write_table

reports_dir, data_dir = project_path(reports_dir), project_path(data_dir)  # from the project root

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm in a notebook without widgets
maps_root = Path(maps_dir) if maps_dir else default_maps_dir()
model_file = Path(model_path) if model_path else Path(data_dir) / "models" / "navigation.dbn"
out = Path(data_dir) / "table2"
sweeps = sorted((maps_root.parents[1] / "docs").glob("sweep*.csv"))
print(f"model {model_file}, test maps {maps_root / 'test'}, output {out}")

# %%
import math

from dbnlab.decision.behaviors import BEHAVIORS, best_static_from_sweep
from dbnlab.navigation.world import map_files

test_maps = map_files(maps_root / "test")[:max_maps]
chosen = list(behaviors) if behaviors else list(BEHAVIORS)
sweep_best = best_static_from_sweep(sweeps[0]) if sweeps else None
if "best-static" in chosen and sweep_best is None and not search_best_static:
    chosen.remove("best-static")
    print("best-static left out: no committed sweep table (docs/sweep*.csv) and search_best_static=False")
print("best static set from the sweep:", sweep_best)
runs_per_map = math.ceil(navigations / len(test_maps))
static_runs = None if static_navigations is None else math.ceil(static_navigations / len(test_maps))
print(f"{len(test_maps)} test maps x {runs_per_map} runs per behaviour"
      + ("" if static_runs is None else f" ({static_runs} for random, hand-tuned and best-static)"))

# %%
table, runs = run_behaviors(
    test_maps, runs=runs_per_map, seed=seed, out=out, behaviors=chosen,
    model=model_file, settings=settings, best_static=sweep_best,
    train_maps=maps_root / "train", best_static_runs=best_static_runs, n_jobs=n_jobs,
    max_time_s=max_time_s, reuse=reuse, static_runs=static_runs, progress=False,
)
from dbnlab.navigation.params import HAND_TUNED

best_static = json.loads((out / "behaviors.json").read_text())["best_static"]
same_as_hand_tuned = best_static is not None and all(
    abs(best_static[k] - HAND_TUNED[k]) < 1e-9 for k in HAND_TUNED)
print("best static set (train maps):", best_static, "- the hand-tuned set" if same_as_hand_tuned else "")
shared = json.loads((out / "behaviors.json").read_text()).get("shared_navigations", {})
for twin, n_shared in shared.items():
    n_twin = int((runs["behavior"] == twin).sum())
    print(f"{twin}: {n_shared} of {n_twin} navigations chose as efficient at every decision, so they are "
          f"efficient's navigations; {n_twin - n_shared} were simulated apart")

# %% [markdown]
# ## Table 2, with the paper's rows beside
#
# Per behaviour: `runs` (navigations), `success_pct` with its Wilson 95 % interval
# (`success_lo`–`success_hi`), `mean_time_s` and `std_time_s` over the **successful**
# navigations (as the figure's middle panel; the paper's "av. time"), the paper's numbers
# (`paper_*`; it has no best-static or ablation row), `aggressive_s` and `shy_s` (mean seconds
# per navigation the operator labelled so), `min_person_distance_m` (mean over navigations of
# the closest approach to a person) and the failures by cause (`estop`: emergency stop;
# `fail_button`: the operator's fail button).

# %%
cols = ["behavior", "runs", "success_pct", "success_lo", "success_hi", "mean_time_s", "std_time_s",
        "paper_success_pct", "paper_mean_time_s", "paper_std_time_s", "aggressive_s", "shy_s",
        "min_person_distance_m", "fail_causes"]
write_table(table[cols], "table2", reports_dir)
print(table[cols].to_string(index=False, float_format=lambda x: f"{x:.1f}", na_rep="–",
                                formatters={"min_person_distance_m": "{:.2f}".format}))

# %%
fig = plot_table2(table)
Image(filename=str(save_figure(fig, "06_table2", reports_dir)))

# %% [markdown]
# ## The same worlds, paired with hand-tuned
#
# Each map and run index is one world (people, sensor noise, operator) that every behaviour
# meets, so every behaviour can be compared with hand-tuned world by world: the worlds where
# only one of the two succeeded (`only_behavior`, `only_reference`), McNemar's exact test of
# equal success on them (`mcnemar_p`: the chance of a split at least this uneven if both
# succeeded equally often), and the time gain over the worlds both succeeded in
# (`time_gain_pct`: positive is faster) with a 95 % bootstrap interval over those worlds.
# Paired, the time gain's interval is much narrower than the two rows' spreads suggest: the
# worlds' own difficulty cancels. The three behaviours that do not decide ran more worlds than
# the model's behaviours; each pair counts the worlds both met.

# %%
paired = paired_comparison(runs, "hand-tuned", rng=np.random.default_rng(seed)) if "hand-tuned" in set(
    runs["behavior"]) else None
if paired is not None:
    write_table(paired, "06_paired", reports_dir)
    print(paired.drop(columns="reference").to_string(index=False, float_format=lambda x: f"{x:.2f}"))
    for r in paired.to_dict("records"):
        g, lo, hi = r["time_gain_pct"], r["time_gain_lo"], r["time_gain_hi"]
        gain = ("no world both succeeded in" if not np.isfinite(g)
                else f"{g:.1f} % faster (95 % interval {lo:.1f} to {hi:.1f})" if g >= 0
                else f"{-g:.1f} % slower (95 % interval {-hi:.1f} to {-lo:.1f})")
        print(f"{r['behavior']}: {r['worlds']} worlds, {r['only_behavior']} succeeded only with it and "
              f"{r['only_reference']} only with hand-tuned (McNemar p = {r['mcnemar_p']:.2f}); {gain}")
else:
    print("hand-tuned did not run: no paired comparison")

# %% [markdown]
# In this report: efficient failed in 2 worlds where hand-tuned succeeded, and never the other
# way round. McNemar's p = 0.50: on 30 worlds, that split is well within chance, so the success
# shortfall below is not evidence that efficient is less safe. On the 28 worlds both succeeded
# in, efficient is 18.0 % faster, with a 95 % interval of 16.3 to 19.5 %: the shortfall against
# the paper's 20 % is not chance. The best static set is 34.8 % faster (34.5 to 35.1) in all
# 120 of its worlds.

# %% [markdown]
# ## Failures by cause, beside the failures the model learned from
#
# The model's failure hazard is learned from the training navigations' failures. A cause that
# is rare there is one the model cannot foresee. Below, every behaviour's failures on the worlds
# that all behaviours meet (the first runs of each test map), and the training data's.

# %%
import pandas as pd

TRAINING = "training data (random schedule)"
outcomes = runs.loc[runs["run"] < runs_per_map, ["behavior", "status", "fail_cause"]]
train_runs_csv = Path(data_dir) / "raw" / "train" / "runs.csv"
if train_runs_csv.is_file():
    train = pd.read_csv(train_runs_csv, usecols=["status", "fail_cause"]).assign(behavior=TRAINING)
    outcomes = pd.concat([outcomes, train], ignore_index=True)
else:
    print(f"{train_runs_csv} not found: the training data's causes are left out")
outcomes["outcome"] = outcomes["fail_cause"].fillna("fail").where(outcomes["status"] != "end", "success")
order = [b for b in [*BEHAVIORS, TRAINING] if b in set(outcomes["behavior"])]
causes = (pd.crosstab(outcomes["behavior"], outcomes["outcome"]).reindex(order)
          .rename_axis(columns=None).reset_index())
write_table(causes, "06_fail_causes", reports_dir)
print(causes.to_string(index=False))

# %% [markdown]
# ## How the decisions were made
#
# Seconds per decision (belief update, projection of every candidate, choice: the mean over
# navigations of each navigation's mean, and the longest) and the share of decisions where no
# confidence class was confident enough, so that failure avoidance chose
# (`share_avoid_failure`). The confidence ablation's navigations that chose as efficient did
# throughout are efficient's, decision times included (the same projections; only the choice
# among them, microseconds, differs).

# %%
ddn = runs[runs["n_decisions"] > 0]
decision_stats = ddn.groupby("behavior").agg(
    navigations=("run_id", "size"), decisions=("n_decisions", "sum"),
    decision_s_mean=("decision_s_mean", "mean"), decision_s_max=("decision_s_max", "max"),
    share_avoid_failure=("share_avoid_failure", "mean"),
).reset_index()
write_table(decision_stats, "06_decisions", reports_dir)
print(decision_stats.to_string(index=False))

# %% [markdown]
# ## Is the model's risk right?
#
# Algorithm 4 projects each candidate *held* until its particles die. The simulator's static
# sweep of the train maps (`docs/sweep.csv`: every one of the 576 sets held for whole
# navigations) measured what those projections forecast. Below, the model's initial belief (a
# navigation's start, nothing observed) projected under every set, beside the sweep's failure
# rate of the set: the rank correlation says whether the model orders the sets by risk, the bins
# whether the level is right. On the right, the same for the DDN navigations above: the chosen
# set's projected failure at the first decision against how the navigations ended.
#
# Printed below, in order: per DDN behaviour, the chosen set's projected failure at the first
# decision and over all decisions against the share of navigations that failed; the 576 sets
# in six bins of equal count by projected failure (`projected_pct` against `measured_pct`, with
# its Wilson 95 % interval; the sweep ran each set on 4 train maps); and the summary.

# %%
from dbnlab.decision.calibration import (
    calibration_summary,
    decision_calibration,
    plot_calibration,
    reliability,
    static_calibration,
)
from dbnlab.model.io import load as load_model

calibration = None
decisions_file = out / "decisions.parquet"
dec_cal = (decision_calibration(pd.read_parquet(decisions_file), runs)
           if decisions_file.is_file() and len(ddn) else None)
if dec_cal is not None:
    print(dec_cal.to_string(index=False, float_format=lambda x: f"{x:.1f}"))
if sweeps:
    sweep_table = pd.read_csv(sweeps[0])
    static_cal = static_calibration(load_model(model_file), sweep_table, rng=np.random.default_rng(seed),
                                    settings=settings, source=str(sweeps[0]))
    named = {"hand-tuned": HAND_TUNED, **({"best-static": best_static} if best_static else {})}
    calibration = calibration_summary(static_cal, named=named)
    bins = reliability(static_cal)
    write_table(bins, "06_calibration", reports_dir)
    print(bins.to_string(index=False, float_format=lambda x: f"{x:.1f}"))
    print(f"\nover the {calibration['n_sets']} sets: Spearman rank correlation of projected and "
          f"measured failure {calibration['spearman']:.2f}; mean projected {calibration['mean_projected_pct']:.1f} %, "
          f"mean measured {calibration['mean_measured_pct']:.1f} %")
    for name in named:
        if calibration.get(name):
            c = calibration[name]
            print(f"{name}: projected {c['projected_pct']:.1f} %, measured {c['measured_pct']:.1f} % "
                  f"in its {c['runs']} sweep navigations")
    fig = plot_calibration(static_cal, named=named, decisions=dec_cal)
    display(Image(filename=str(save_figure(fig, "06_calibration", reports_dir))))
else:
    print("no committed sweep table (docs/sweep*.csv): the static sets' calibration is left out")

# %% [markdown]
# In this report: the model orders the sets by risk (Spearman 0.79) and its level is right at
# both ends — the sixth of the sets it forecasts safest, 19.1 % projected and 18.2 % measured;
# the riskiest sixth, 91.7 % and 91.1 % — but too high between them (40.5, 64.6, 78.9 and
# 87.0 % projected against 19.5, 35.9, 56.8 and 74.0 % measured). The hand-tuned and best
# static sets, which never failed in the sweep, are projected to fail in 60.8 % and 69.8 % of
# navigations. During the DDN navigations the chosen set's projected failure (efficient: 57.5 %
# at the first decision, 41.8 % over all decisions) is far above the 6.7 % of efficient's
# navigations that failed.

# %% [markdown]
# ### What the efficient objective asks for
#
# Efficient's reward is the success, discounted per step: the discount says how much risk a
# second saved is worth. Below, by the sweep's own measurements (no model involved), the static
# set the objective prefers at each discount (`utility`: the set's success rate times the
# discount to the power of its mean successful time in 0.4-s steps), and beside it, at the
# report's discount, the set the model prefers from a navigation's start (its projections
# above). A discount at which the measured optimum often fails asks for speed at that risk,
# however good the model.

# %%
from dbnlab.decision.calibration import objective_optimum, preferred_set
from dbnlab.navigation.params import PARAMETER_NAMES
from dbnlab.decision.rewards import DEFAULT_DISCOUNT

objective = None
if sweeps:
    discount = float(settings.get("discount", DEFAULT_DISCOUNT))
    optimum = objective_optimum(sweep_table, sorted({0.95, 0.96, 0.97, 0.975, 0.98, 0.99, discount}),
                                controls=PARAMETER_NAMES)
    write_table(optimum, "06_objective_optimum", reports_dir, float_format="%.3f")
    print(optimum.to_string(index=False, float_format=lambda x: f"{x:.3f}"))
    at = optimum[optimum["discount"] == discount].iloc[0]
    model_pick = preferred_set(static_cal, start=HAND_TUNED)  # the set in force at the start
    objective = {
        "discount": discount,
        "measured_optimum": at.to_dict(),
        "model_optimum_at_start": {**{c: float(model_pick[c]) for c in PARAMETER_NAMES},
                                   "projected_fail_pct": float(model_pick["projected_fail_pct"]),
                                   "measured_fail_pct": float(model_pick["measured_fail_pct"])},
        "smallest_discount_preferring_full_success": next(
            (float(r["discount"]) for _, r in optimum.iterrows() if r["success_pct"] >= 100), None),
    }

    def as_set(r):
        return ", ".join(f"{c}={float(r[c]):g}" for c in PARAMETER_NAMES)

    print(f"\nat the report's discount {discount:g}, the sweep's optimum: {as_set(at)} "
          f"({at['success_pct']:.0f} % success in {at['mean_time_s']:.1f} s)")
    print(f"the model's preferred set from a navigation's start: {as_set(model_pick)} (projected "
          f"failure {float(model_pick['projected_fail_pct']):.1f} %, measured in the sweep "
          f"{float(model_pick['measured_fail_pct']):.1f} %)")
    print("smallest discount whose measured optimum never failed in the sweep:",
          objective["smallest_discount_preferring_full_success"])

# %% [markdown]
# ## The claims, checked on the test maps
#
# The paper's Table 2 and §5.2, read as checks: efficient succeeds as often as hand-tuned (both
# 98 % in the paper) and is faster by about a fifth (25.4 s against 32.3 s: 21 %; checked as
# at least 20 %); friendly is more pleasant (here: fewer seconds labelled aggressive than
# efficient); mixed keeps efficient's success (98 %; checked as at least 95 %) with friendly's
# comfort, between the two; random fails often (40 % success; checked as at most 60 %). The raw
# checks first (gains in %, differences in points or seconds), then each claim in words.

# %%
t = table.set_index("behavior")


def get(b, c):
    return float(t.loc[b, c]) if b in t.index else float("nan")


checks = {
    "efficient_success_ge_hand_tuned": get("efficient", "success_pct") >= get("hand-tuned", "success_pct"),
    "efficient_time_gain_vs_hand_tuned_pct": 100 * (1 - get("efficient", "mean_time_s") / get("hand-tuned", "mean_time_s")),
    "friendly_aggressive_s_minus_efficient": get("friendly", "aggressive_s") - get("efficient", "aggressive_s"),
    "mixed_success_pct": get("mixed", "success_pct"),
    "random_success_pct": get("random", "success_pct"),
    "efficient_minus_best_static_success_pct": get("efficient", "success_pct") - get("best-static", "success_pct"),
    "efficient_time_gain_vs_best_static_pct": 100 * (1 - get("efficient", "mean_time_s") / get("best-static", "mean_time_s")),
    "confidence_ablation_success_pct_change": get("efficient-no-confidence", "success_pct") - get("efficient", "success_pct"),
}
checks["efficient_time_20pct_lower"] = checks["efficient_time_gain_vs_hand_tuned_pct"] >= 20
checks["friendly_fewer_aggressive"] = checks["friendly_aggressive_s_minus_efficient"] < 0
checks["mixed_success_ge_95"] = checks["mixed_success_pct"] >= 95
checks["random_le_60"] = checks["random_success_pct"] <= 60


def between(column):
    """mixed strictly between efficient and friendly on ``column``."""
    lo, hi = sorted((get("efficient", column), get("friendly", column)))
    return bool(lo < get("mixed", column) < hi)


checks["mixed_between_on_time"] = between("mean_time_s")
checks["mixed_between_on_aggressive_s"] = between("aggressive_s")
for k, v in checks.items():
    print(f"{k:45s} {v if isinstance(v, (bool, np.bool_)) else f'{v:.2f}'}")

# %% [markdown]
# The paper's claims in words: each one holds or does not, with the numbers it rests on.

# %%
E, H, F, M = "efficient", "hand-tuned", "friendly", "mixed"
pair = (paired.set_index("behavior").loc[E] if paired is not None and E in set(paired["behavior"])
        else pd.Series({"mcnemar_p": np.nan, "time_gain_pct": np.nan, "time_gain_lo": np.nan,
                        "time_gain_hi": np.nan}))
paired_context = {}  # the same claims on the worlds both met (above), printed beside the verdicts
if np.isfinite(pair["mcnemar_p"]):
    paired_context["efficient succeeds at least as often as hand-tuned"] = (
        f"McNemar p = {pair['mcnemar_p']:.2f} on the same worlds")
if np.isfinite(pair["time_gain_pct"]):
    paired_context["efficient is at least 20 % faster than hand-tuned"] = (
        f"{pair['time_gain_pct']:.1f} % faster on the worlds both succeeded in, 95 % interval "
        f"{pair['time_gain_lo']:.1f} to {pair['time_gain_hi']:.1f}")
claims = [  # (claim, holds, the numbers it rests on)
    ("efficient succeeds at least as often as hand-tuned", checks["efficient_success_ge_hand_tuned"],
     {"efficient %": get(E, "success_pct"), "hand-tuned %": get(H, "success_pct")}),
    ("efficient is at least 20 % faster than hand-tuned", checks["efficient_time_20pct_lower"],
     {"% faster": checks["efficient_time_gain_vs_hand_tuned_pct"]}),
    ("friendly is labelled aggressive less than efficient", checks["friendly_fewer_aggressive"],
     {"friendly s": get(F, "aggressive_s"), "efficient s": get(E, "aggressive_s")}),
    ("mixed succeeds in 95 % or more", checks["mixed_success_ge_95"], {"%": checks["mixed_success_pct"]}),
    ("mixed sits between efficient and friendly (time and aggressive seconds)",
     checks["mixed_between_on_time"] and checks["mixed_between_on_aggressive_s"],
     {"s mixed": get(M, "mean_time_s"), "s efficient": get(E, "mean_time_s"), "s friendly": get(F, "mean_time_s"),
      "aggressive s mixed": get(M, "aggressive_s"), "aggressive s efficient": get(E, "aggressive_s"),
      "aggressive s friendly": get(F, "aggressive_s")}),
    ("random succeeds in 60 % or less", checks["random_le_60"], {"%": checks["random_success_pct"]}),
    ("efficient against best-static, either way", None,
     {"% faster (negative: slower)": checks["efficient_time_gain_vs_best_static_pct"],
      "success points": checks["efficient_minus_best_static_success_pct"]}),
]
for claim, ok, numbers in claims:
    measured = all(np.isfinite(v) for v in numbers.values())
    verdict = ("not measured (a behaviour did not run or never succeeded)" if not measured
               else "reported" if ok is None else "holds" if ok else "DOES NOT HOLD")
    context = f" ({paired_context[claim]})" if claim in paired_context else ""
    print(f"{verdict:13s}  {claim}: " + ", ".join(f"{v:.1f} {k}" for k, v in numbers.items()) + context)

# %%
write_metrics("06-table2", {
    "navigations_per_behavior": {b: int(n) for b, n in zip(table["behavior"], table["runs"])},
    "table2": {r["behavior"]: {k: r[k] for k in ("success_pct", "success_lo", "success_hi", "mean_time_s",
                                                   "std_time_s", "aggressive_s", "shy_s")}
               for r in table.to_dict("records")},
    "paper": PAPER_TABLE2,
    "best_static": best_static,
    "best_static_equals_hand_tuned": bool(same_as_hand_tuned),
    "checks": {k: (bool(v) if isinstance(v, (bool, np.bool_)) else float(v)) for k, v in checks.items()},
    "decision_s_mean": float(ddn["decision_s_mean"].mean()) if len(ddn) else None,
    "calibration": calibration,
    "paired_with_hand_tuned": None if paired is None else paired.to_dict("records"),
    "objective": objective,
    "decision_calibration": None if dec_cal is None else dec_cal.to_dict("records"),
    "test_maps": sorted(runs["map"].unique().tolist()),
}, reports_dir)
