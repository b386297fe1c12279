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
n_folds = 10
max_iter = 30
tol = 1e-3  # EM stops when an iteration gains less than this (nats per step)
hmm_states = 20
history_lags = 3  # steps of history of the boosted-trees reference
history_rounds = 30  # its boosting rounds
n_boot = 1000
timeline_run = None  # run drawn on the Viterbi timeline (None: the run with most zone changes)
window_sensitivity = 1  # also run Table 1 on features with this window (ticks); None: skip
unseen_runs = 5  # navigations per test map and schedule predicted by the saved model; 0: skip
maps_dir = None  # None: the project's data/maps (the unseen navigations run on test/)
reuse = True  # read the folds of an identical earlier run (same data, model, parameters, code) from data_dir/interim/stages

# %% [markdown]
# # 05 — Table 1: one-step prediction of the robot's behaviour (paper §5.1)
#
# n-fold cross-validation over runs: every run is in exactly one test fold. In every fold the
# DBN with the structure chosen in notebook 04 is learned by exact EM on the other folds, and at
# every step of every test run it predicts each of the 14 non-parameter variables one step
# ahead — the argmax of `predict_next`, given the run so far and the parameters in force — scored
# against the value that came. Beside the paper's "same-as-before" predictor, four baselines in
# the same folds: a DBN without hidden variables (counting), a flat HMM with one hidden variable
# of `hmm_states` (20) states (the approach of the paper's reference [22]), a multinomial
# logistic-regression classifier per variable on the current observed state and the next
# parameters, and gradient-boosted trees per variable on the last three observed states and the
# next parameters (`history`). The last is not a model of the robot: it shows how much one-step
# accuracy the data allow with more history than a first-order model reads, so that a variable
# where nothing beats same-as-before can be told from one where the DBN misses something.
# Intervals: 95 % bootstrap over runs.

# %%
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np
import pandas as pd
from IPython.display import Image, display

from dbnlab.experiments import crossval as C
from dbnlab.experiments import explain as E
from dbnlab.experiments import learning as L
from dbnlab.experiments import table1 as T1
from dbnlab.experiments.reuse import stage_dir
from dbnlab.model.dbn import DBN
from dbnlab.paths import project_path
from dbnlab.report import save_figure, write_metrics, write_table

reports_dir, data_dir = project_path(reports_dir), project_path(data_dir)  # from the project root

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm in a notebook without widgets
data, _ = L.load_dataset(data_dir)
model = DBN.load(Path(data_dir) / L.MODEL_FILE)
print(model.summary())
print(f"{len(data)} rows, {data['run'].nunique()} runs, {n_folds} folds")

# %% [markdown]
# ## Cross-validation
#
# A stage: the per-run counts of every fold are kept in `data/interim/stages/05-crossval/` and
# read back while the dataset, the model, the parameters and the code are unchanged.
#
# The table: well-guessed one-step predictions (%) per variable and their mean (last row).
# `same_as_before_pct` and `dbn_pct`, the two predictors of the paper's table; `improvement`, the
# DBN minus same-as-before in points, with its 95 % bootstrap interval (`improvement_low`,
# `improvement_high`); the baselines `no_hidden_pct` (DBN without hidden variables),
# `flat_hmm_pct`, `classifier_pct` (logistic regression) and `history_pct` (boosted trees on
# the last three steps); the paper's Table 1 in the `paper_*` columns. `reports/table1.csv` has
# every predictor's interval too. In the figure, bars are this report's predictors (error bars:
# the 95 % intervals; the y axis does not start at 0), the star and the dash the paper's DBN
# and same-as-before.

# %%
cv, reused_cv = C.cross_validate_stage(stage_dir(data_dir, "05-crossval"), data, model,
                                       n_folds=n_folds, seed=seed, n_jobs=n_jobs,
                                       max_iter=max_iter, tol=tol, hmm_states=hmm_states,
                                       history_lags=history_lags, history_rounds=history_rounds,
                                       force=not reuse)
print("cross-validation reused (inputs unchanged)" if reused_cv else "cross-validation run")
direct = C.same_as_before_accuracy(data, cv.variables)
np.testing.assert_allclose(cv.accuracy()["same_as_before"].to_numpy(),
                           direct.loc[list(cv.variables)].to_numpy(), atol=1e-9)
table = T1.build_table1(cv, rng=np.random.default_rng(seed), n_boot=n_boot)
write_table(table, "table1", reports_dir)
display(Image(filename=str(save_figure(T1.plot_table1(table), "table1", reports_dir))))
table[["variable", "same_as_before_pct", "dbn_pct", "improvement", "improvement_low",
       "improvement_high", "no_hidden_pct", "flat_hmm_pct", "classifier_pct", "history_pct",
       "paper_same_as_before_pct", "paper_dbn_pct", "paper_improvement"]].round(1)

# %% [markdown]
# ## Where persistence cannot help
#
# Same-as-before is right whenever a value does not change; the steps where it changes are
# where a model must earn its keep. Per variable: the share of such steps (`changed_pct`), each
# predictor's accuracy on them (`*_change_pct`; same-as-before's is 0 by construction), and the
# mean negative log-probability (nats per step, all steps, lower is better) that the predictors
# with distributions gave to the value that came (`*_nats`).

# %%
changes = T1.change_table(cv)
write_table(changes, "table1_changes", reports_dir)
changes.round(2)

# %% [markdown]
# ## What the table says, plainly
#
# Generated from the two tables above: the mean improvement beside the paper's, the variables
# where the DBN does not beat same-as-before, and every variable where a baseline beats the DBN
# ("On mean" is the mean row).

# %%
lines = T1.verdict(table, changes=changes)
for line in lines:
    print(line)

# %% [markdown]
# ## Sensitivity: how smooth the features are
#
# The feature window (notebook 02) sets how often a discretised value changes, hence how hard
# same-as-before is to beat. The same table on features over a shorter window, from the same
# raw logs, with the same structure and hidden cardinalities and the same folds (the flat HMM
# and the two classifiers left out for time): the regime nearer the paper's, where
# same-as-before is right less often. Here the window is `window_sensitivity` ticks (1 tick:
# 0.4 s, no smoothing); the table is `reports/table1_window1.md`.

# %%
train_raw = Path(data_dir) / "raw" / "train"  # written by notebook 01
sensitivity = bool(window_sensitivity) and (train_raw / "runs.csv").is_file()
if window_sensitivity and not sensitivity:
    print(f"no raw training logs in {train_raw}: the window sensitivity is skipped")
if sensitivity:
    from dbnlab.features.dataset import build_dataset

    alt = build_dataset(train_raw,
                        Path(data_dir) / "interim" / f"window{window_sensitivity}", seed=seed,
                        window=int(window_sensitivity), progress=False, n_jobs=n_jobs)
    meta = model.metadata
    alt_template = L.default_template(meta.get("variant"), meta.get("n_env"), meta.get("n_state"),
                                      states_from=alt.discretisers,
                                      rng=np.random.default_rng(seed))
    cv_w, _ = C.cross_validate_stage(
        stage_dir(data_dir, f"05-crossval-window{window_sensitivity}"), alt.data, alt_template,
        n_folds=n_folds, seed=seed, n_jobs=n_jobs, max_iter=max_iter, tol=tol, force=not reuse,
        baselines=("same_as_before", "no_hidden"))
    table_w = T1.build_table1(cv_w, rng=np.random.default_rng(seed), n_boot=n_boot)
    write_table(table_w, f"table1_window{window_sensitivity}", reports_dir)
    mean_w = table_w.set_index("variable").loc[T1.MEAN_ROW]
    wins_w = int((table_w["improvement"].iloc[:-1] > 0).sum())
    print(f"window {window_sensitivity} tick(s): same-as-before {mean_w['same_as_before_pct']:.1f} %, "
          f"DBN {mean_w['dbn_pct']:.1f} % ({mean_w['improvement']:+.1f} points; the DBN is ahead on "
          f"{wins_w} of {len(table_w) - 1} variables)")
    display(table_w[["variable", "same_as_before_pct", "dbn_pct", "improvement", "no_hidden_pct",
                     "paper_same_as_before_pct", "paper_dbn_pct"]].round(1))

# %% [markdown]
# ## Beyond the training runs: unseen maps, and the parameters held
#
# The folds above hold out runs of the training maps under the training schedule. The saved
# model (learned on all of them in notebook 04) is also asked to predict navigations of the test
# maps, which it has never seen: under the random schedule (new places, the same schedule) and
# under the hand-tuned set held for the whole navigation (the regime the decision layer creates:
# the parameters stay put). The navigations are simulated here and read through the features'
# online path, as `dbnlab explain` reads any raw logs; nothing is learned or chosen on them.
# The table below gives the DBN's improvement over same-as-before (points) per variable under
# each schedule; `reports/table1_unseen.md` has both predictors' accuracies beside the
# cross-validated ones.

# %%
unseen_rows = []
if unseen_runs:
    from dbnlab.features.dataset import default_maps_dir
    from dbnlab.navigation.sim import simulate_many

    unseen_maps = sorted((Path(maps_dir) if maps_dir else default_maps_dir()).joinpath("test").glob("*.json"))
    unseen_seeds = np.random.SeedSequence(seed).spawn(2)
    for schedule, ss in zip(("random", "hand-tuned"), unseen_seeds):
        _, logs = simulate_many(unseen_maps, unseen_runs, schedule, int(ss.generate_state(1)[0]),
                                n_jobs=n_jobs, progress=False)
        rows_u, _ = E.observe_logs(model, logs)
        summary_u = E.explain(model, rows_u).summary
        summary_u.insert(0, "schedule", schedule)
        summary_u.insert(1, "navigations", len(logs))
        unseen_rows.append(summary_u)
    unseen = pd.concat(unseen_rows, ignore_index=True)
    cv_cols = table.set_index("variable")[["same_as_before_pct", "dbn_pct"]].rename(
        columns={"same_as_before_pct": "cv_same_as_before_pct", "dbn_pct": "cv_dbn_pct"})
    unseen = unseen.join(cv_cols, on="variable")
    write_table(unseen, "table1_unseen", reports_dir)
    for schedule, part in unseen.groupby("schedule", sort=False):
        mean_u = part.set_index("variable").loc["mean"]
        ahead = int((part["improvement"].iloc[:-1] > 0).sum())
        behind = part.loc[part["improvement"] < 0, "variable"].tolist()
        print(f"{schedule} on the test maps ({int(mean_u['navigations'])} navigations): DBN "
              f"{mean_u['dbn_pct']:.1f} %, same-as-before {mean_u['same_as_before_pct']:.1f} % "
              f"({mean_u['improvement']:+.2f} points; ahead on {ahead} of {len(part) - 1}"
              + (f", behind on {', '.join(behind)}" if behind else "") + ")")
    display_u = unseen.pivot_table(index="variable", columns="schedule", values="improvement", sort=False)
    display(display_u.round(2))

# %% [markdown]
# ## Explanation: what the hidden variables discovered
#
# The Viterbi trajectory of the saved model (learned on all runs in notebook 04) over every run;
# each hidden state is profiled by the observed values it makes likely and by the zones of the
# map where it occurs (the simulator's ground-truth `truth_zone`, read here for analysis only).
# `steps` and `share_pct`: the training steps the Viterbi path spends in the state. `likely`:
# up to four observed values with the largest lift, each as `variable=value p% xL` — the value
# holds at p % of the state's steps, L times as often as over all steps (only values at 20 % of
# the state's steps or more and a lift of 1.25 or more); a k-means state comes with the interval
# of the feature it stands for, as `obstacle_distance=q0 (< 0.958 m)`. `zones`: where the state occurs.

# %%
path = model.viterbi(C.observed_frame(model, data))
raw_dir = Path(data_dir) / "raw" / "train"  # written by notebook 01
times = L.dataset_times(data_dir, data)
zones = (E.zones_for(data.assign(t=times), raw_dir)
         if raw_dir.is_dir() and times is not None else None)
profiles = E.hidden_state_profiles(model, data, path, zones=zones)
write_table(profiles, "hidden_states", reports_dir, float_format="%.1f")
with pd.option_context("display.max_colwidth", None, "display.width", 250):
    print(profiles[["hidden", "state", "steps", "share_pct", "likely"]
                   + (["zones"] if "zones" in profiles else [])]
          .to_string(index=False, float_format=lambda x: f"{x:.1f}"))

# %% [markdown]
# One training run over time (the one whose ground-truth zone changes most often): the Viterbi
# states of both hidden variables, the zone it drives through, and four observed variables.
# A colour is a state within each band; the bands' legends are separate.

# %%
if timeline_run is None:
    if zones is not None and zones.notna().any():
        zone_changes = zones.groupby(data["run"], sort=False).agg(
            lambda z: int((z != z.shift()).sum()))
        timeline_run = zone_changes.idxmax()
    else:
        timeline_run = data.groupby("run", sort=False).size().idxmax()
mask = (data["run"] == timeline_run).to_numpy()
run_rows = data.loc[mask] if times is None else data.loc[mask].assign(t=times.loc[mask])
fig = E.plot_viterbi_timeline(model, run_rows, path.loc[mask],
                              zones=None if zones is None else zones.loc[mask],
                              title=f"run {timeline_run}: Viterbi hidden trajectory")
Image(filename=str(save_figure(fig, "viterbi_timeline", reports_dir)))

# %%
recording = E.record_viterbi(model, run_rows, path.loc[mask], run=timeline_run,
                             raw_dir=raw_dir, reports_dir=reports_dir)
print(recording or "no raw log / map for this run: the Viterbi path is not recorded")

# %%
m = T1.metrics(table, cv, changes)
m.update({
    "verdict": lines,
    "same_as_before_two_ways_agree": True,
    "hidden_states": profiles[["hidden", "state", "share_pct", "likely"]
                              + (["zones"] if "zones" in profiles else [])].to_dict(orient="records"),
    "timeline_run": str(timeline_run),
    "recording": None if recording is None else str(Path(recording).relative_to(reports_dir)),
    "fold_n_iter": {p: [i.get("n_iter") for i in cv.info[p]] for p in ("dbn", "flat_hmm")},
    "stages_reused": {"crossval": bool(reused_cv)},
})
if unseen_rows:
    m["unseen"] = {
        schedule: {
            "navigations": int(part["navigations"].iloc[0]),
            "same_as_before_pct": round(float(part["same_as_before_pct"].iloc[-1]), 2),
            "dbn_pct": round(float(part["dbn_pct"].iloc[-1]), 2),
            "improvement": round(float(part["improvement"].iloc[-1]), 2),
            "dbn_ahead_on": int((part["improvement"].iloc[:-1] > 0).sum()),
            "per_variable_improvement": {r["variable"]: round(float(r["improvement"]), 2)
                                         for _, r in part.iloc[:-1].iterrows()},
        }
        for schedule, part in unseen.groupby("schedule", sort=False)
    }
if sensitivity:
    m["window_sensitivity"] = {
        "window_ticks": int(window_sensitivity),
        "same_as_before_pct": round(float(mean_w["same_as_before_pct"]), 2),
        "dbn_pct": round(float(mean_w["dbn_pct"]), 2),
        "improvement": round(float(mean_w["improvement"]), 2),
        "dbn_ahead_on": wins_w,
        "per_variable_improvement": {r["variable"]: round(float(r["improvement"]), 2)
                                     for _, r in table_w.iloc[:-1].iterrows()},
    }
write_metrics("05-table1", m, reports_dir)
