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
variants = None  # structure variants to compare (None: every variant of the structure module)
n_env = [3, 5]  # hidden environment cardinalities
n_state = [4, 6]  # hidden state cardinalities
holdout_fraction = 0.2
max_iter = 30
tol = 1e-3  # EM stops when an iteration gains less than this (nats per step)
n_init = 1
particle_max_iter = 10
n_particles = 500
validation_runs = 3  # hand-tuned navigations per train map that break near-ties between structures (0: none)
calibration_runs = 0  # random-static navigations per train map that recalibrate the saved model's failure hazard (0: none)
calibration_check_runs = 0  # more of them (another seed) to check the recalibration (0: none)
maps_dir = None  # None: the project's data/maps (the validation runs use train/)
reuse = True  # read the results of identical earlier runs (same data, parameters, code) from data_dir/interim/stages

# %% [markdown]
# # 04 — Learning the navigation DBN (paper §3)
#
# The discrete navigation dataset (notebooks 01–02) is split by runs into a training part and a
# held-out part. Every candidate structure — each structure variant of the navigation model with
# each pair of hidden cardinalities — is learned by exact EM on the training runs and scored by
# its held-out log-likelihood per step; the rule below chooses one among the best. On that
# structure, exact EM and the paper's particle EM are run from the same seed and compared:
# log-likelihood per iteration, iterations to convergence, time per iteration. Finally the
# chosen structure is learned on all runs and saved, with its discretisers and confidence
# counts, to `data/models/navigation.dbn` — the model Table 1 cross-validates and the decision
# layer loads.
# The three are stages: their results are kept in `data/interim/stages/` and read back while the
# dataset, the parameters and the code are unchanged.

# %%
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np
import pandas as pd
from IPython.display import Image, display

from dbnlab.experiments import learning as L
from dbnlab.experiments.reuse import stage_dir
from dbnlab.model.dbn import DBN
from dbnlab.paths import project_path
from dbnlab.report import save_figure, write_metrics, write_table

reports_dir, data_dir = project_path(reports_dir), project_path(data_dir)  # from the project root

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm in a notebook without widgets
data, discretisers = L.load_dataset(data_dir)
train, heldout = L.heldout_split(data, holdout_fraction, seed=seed)
print(f"{len(data)} rows in {data['run'].nunique()} runs; "
      f"training {train['run'].nunique()} runs, held out {heldout['run'].nunique()} runs")

# %% [markdown]
# ## Structure variants and hidden cardinalities
#
# Held-out log-likelihood per step (nats, higher is better) and the one-step accuracy Table 1
# scores (`heldout_accuracy_pct`, mean over the 14 non-parameter variables). Candidates are named
# `variant/envN/stateM`: N states of `hidden_env`, M of `hidden_state`. Held-out
# log-likelihoods within 0.05 nats per step of the best are treated as equal (EM's local optima
# move them by about that much). Among those, the chosen structure is the one whose *failure*
# forecasts carry over best to hand-tuned navigations of the train maps (the validation runs:
# `validation_fail_ll_per_step`, and `validation_expected_fails` against `validation_fails`);
# without validation runs it would be the one that best predicts the mission status one step
# ahead on the held-out runs (`heldout_status_ll_per_step`: the ends and failures the decision
# layer acts on). The validation runs matter because the decision layer runs the model under
# schedules that hold the parameters, which the random training runs never do, and held-out
# random runs cannot tell which failure hazard carries over.
#
# The figure ranks every candidate (shaded: the tie band; star: the chosen one); the table
# below it lists the 12 best by held-out log-likelihood, and `reports/learning_structures.md`
# all 63.

# %%
from dbnlab.features import structure
from dbnlab.features.dataset import default_maps_dir

seeds = np.random.SeedSequence(seed).spawn(6)
train_maps = (Path(maps_dir) if maps_dir else default_maps_dir()) / "train"
validation = None
if validation_runs and discretisers is not None:
    validation = L.policy_validation(train_maps,
                                     discretisers, runs=validation_runs,
                                     seed=int(seeds[4].generate_state(1)[0]), n_jobs=n_jobs)
    print(f"validation: {validation['run'].nunique()} hand-tuned navigations of the train maps, "
          f"{len(validation)} rows")
variant_list = list(variants) if variants is not None else list(structure.BUILDABLE)
states_from = discretisers if discretisers is not None else data
candidates = L.navigation_candidates(variant_list, n_env, n_state, states_from=states_from,
                                     rng=np.random.default_rng(seeds[0]))
comparison, reused_structures = L.compare_structures_stage(
    stage_dir(data_dir, "04-structures"), candidates, train, heldout,
    seed=int(seeds[1].generate_state(1)[0]), max_iter=max_iter, tol=tol, n_init=n_init,
    n_jobs=n_jobs, force=not reuse, validation=validation)
print("structure comparison reused (inputs unchanged)" if reused_structures else "structures learned")
chosen = L.choose_structure(comparison)
write_table(comparison.drop(columns=list(L.WALL_CLOCK), errors="ignore"), "learning_structures",
            reports_dir, float_format="%.4f")
display(Image(filename=str(save_figure(L.plot_structures(comparison, chosen=chosen["candidate"]),
                                        "learning_structures", reports_dir))))
shown = ["candidate", "n_parameters", "heldout_ll_per_step", "heldout_accuracy_pct",
         "heldout_status_ll_per_step", "validation_fail_ll_per_step", "validation_expected_fails",
         "validation_fails"]
print(comparison.sort_values("heldout_ll_per_step", ascending=False)[shown].head(12)
      .to_string(index=False, float_format=lambda x: f"{x:.4f}"))

# %%
best_ll = comparison["heldout_ll_per_step"].max()
near = comparison.loc[comparison["heldout_ll_per_step"] >= best_ll - L.TIE_NATS_PER_STEP]
print(f"within {L.TIE_NATS_PER_STEP} nats/step of the best held-out log-likelihood: "
      f"{', '.join(near['candidate'])}")
print(f"chosen: {chosen['candidate']} (held-out {chosen['heldout_ll_per_step']:.4f} nats/step, "
      f"mission status {chosen['heldout_status_ll_per_step']:.4f} nats/step held out, "
      f"failures on the validation runs: {chosen['validation_expected_fails']:.1f} forecast, "
      f"{chosen['validation_fails']:.0f} happened, "
      f"one-step accuracy {chosen['heldout_accuracy_pct']:.1f} %)")
template = candidates[chosen["candidate"]]

# %% [markdown]
# ## Exact EM against the paper's particle EM, on the chosen structure
#
# Both start from random CPDs drawn from the same seed; exact EM runs at most `max_iter` (here
# 40) iterations, particle EM at most `particle_max_iter` (10) with `n_particles` (500)
# particles. The exact log-likelihood of the learned models is computed for both
# (`train_ll_per_step`, `heldout_ll_per_step`; particle EM's own history, in the figure, is its
# particle estimate). `iter_to_99pct`: the iteration by which 99 % of the
# run's log-likelihood gain was made (when the learning "stabilised", as the paper puts it: it
# reports fewer than 10 iterations); `iter_to_tol`: the first iteration gaining less than `tol`
# (0.001) nats per step, empty when none did. `converged` is EM's own stopping test, on its
# objective (the log-likelihood plus the log-density of its Dirichlet prior): it can be met while
# the log-likelihood alone still gains more than `tol` per step. In this report the exact run met
# it only at its 40th and last iteration, with its log-likelihood still rising (the figure's
# right panel); particle EM stopped at its budget.

# %%
history, em_summary, em_models, reused_em = L.compare_em_stage(
    stage_dir(data_dir, "04-em"), template, train, heldout,
    seed=int(seeds[2].generate_state(1)[0]),
    max_iter={"exact": max_iter, "particle": particle_max_iter}, tol=tol, n_particles=n_particles,
    n_jobs=n_jobs, force=not reuse,
)
write_table(em_summary.drop(columns=list(L.WALL_CLOCK)), "learning_em", reports_dir,
            float_format="%.4f")
display(Image(filename=str(save_figure(L.plot_em_history(history), "learning_em_history", reports_dir))))
for method, r in em_summary.set_index("method").iterrows():
    print(f"{method} EM: {int(r['n_iter'])} iterations, 99 % of the gain by iteration "
          f"{r['iter_to_99pct']}, {r['seconds_per_iter']:.2f} s per iteration; held-out "
          f"{r['heldout_ll_per_step']:.4f} nats/step, one-step accuracy {r['heldout_accuracy_pct']:.2f} %")
em_summary

# %% [markdown]
# ## The model everything downstream uses
#
# The chosen structure learned by exact EM on all the runs, 240 here (`*`: hidden; `[t-1]`: a
# parent at the previous step).

# %%
final, final_info, reused_final = L.learn_navigation_stage(
    stage_dir(data_dir, "04-final"), template, data, method="exact",
    seed=int(seeds[3].generate_state(1)[0]), max_iter=max_iter, tol=tol, n_init=n_init,
    discretisers=discretisers, force=not reuse,
)
print(final.summary())
print(f"{final_info['n_iter']} EM iterations, converged={final_info['converged']}, "
      f"{final_info['seconds_per_iter']:.2f} s/iteration"
      f"{' (reused: inputs unchanged)' if reused_final else ''}")

# %% [markdown]
# ## Recalibrating the failure hazard on navigations that hold their parameters (optional)
#
# The training runs change the parameters every 2–10 s, as in the paper; the decision layer
# compares candidates it projects *held*, and what a parameter set does to the risk of failure
# builds up while it is held. With `calibration_runs` > 0 the saved model's hazard is
# recalibrated on navigations of the train maps that each hold one parameter set drawn
# uniformly (`random-static`): a logistic correction of the learned model's one-step failure
# log-odds, one term per state of each controllable parent of `mission_status` and per pair of
# them, L2-penalised (`dbnlab.learning.hazard`). The table then checks it on more such
# navigations (another seed), by the top speed they held: failures forecast by each model's
# one-step hazard against those that happened. Table 1 (notebook 05) learns its models in each
# fold without it.
#
# The paper profile leaves it off. Measured outside this report, on the saved model's hazard
# with 60 navigations per train map (and 15 to check): the corrected hazard forecast the held
# sets' one-step failures better (at 0.55 m/s 12.8 for 13 that happened, against 21.2), but the
# efficient behaviour failed more often on the train maps (48 navigations at each of two seeds:
# 91.7 % and 85.4 % success, against 97.9 % and 89.6 %, in the same times), for about three
# more minutes of report (the settings and numbers are in `src/dbnlab/profiles.py`).

# %%
from dbnlab.learning import hazard as H

decision_model, correction, calibration_check = final, None, None
if calibration_runs and discretisers is not None:
    if H.controllable_parents(final):
        decision_model, correction, calibration_check = L.calibrate_hazard(
            final, train_maps, discretisers, runs=calibration_runs, check_runs=calibration_check_runs,
            seed=int(seeds[5].generate_state(1)[0]), n_jobs=n_jobs)
        print(f"correction fitted on {correction.n_runs} navigations, {correction.n_rows} steps, "
              f"{correction.n_failures} failures: negative log-likelihood "
              f"{correction.nll_before:.1f} -> {correction.nll_after:.1f} nats")
        write_table(H.correction_table(correction, final), "learning_hazard_correction", reports_dir,
                    float_format="%.3f")
        if calibration_check is not None:
            write_table(calibration_check, "learning_hazard_check", reports_dir, float_format="%.2f")
    else:
        print("the chosen structure's mission status reads no parameter: nothing to recalibrate")
else:
    print("hazard correction off (calibration_runs = 0): the saved model is the EM model")
calibration_check

# %%
model_path = L.save_navigation_model(decision_model, Path(data_dir) / L.MODEL_FILE)
reloaded = DBN.load(model_path)
same = all(
    np.array_equal(a, b)
    for a, b in zip(decision_model.predict_next(L.observed_frame(decision_model, heldout)).values(),
                    reloaded.predict_next(L.observed_frame(reloaded, heldout)).values())
)
assert same, "the saved model does not reproduce the learned model's predictions"
assert reloaded.confidence_counts_ is not None, "confidence counts were not saved"
print(f"saved to {model_path}" + (" (with the hazard correction)" if correction is not None else ""))
# Wall-clock times apart: every other table and figure is a function of the data and the seed.
timings = L.timings_table(comparison, em_summary, final_info)
write_table(timings, "learning_timings", reports_dir, float_format="%.4f")
timings

# %%
by_method = em_summary.set_index("method")
write_metrics("04-learning", {
    "n_rows": len(data),
    "n_runs": int(data["run"].nunique()),
    "chosen": str(chosen["candidate"]),
    "chosen_variant": chosen["variant"],
    "chosen_n_env": int(chosen["n_env"]),
    "chosen_n_state": int(chosen["n_state"]),
    "structures": comparison[["candidate", "heldout_ll_per_step", "heldout_accuracy_pct", "heldout_status_ll_per_step",
                              "validation_fail_ll_per_step", "validation_expected_fails", "validation_fails", "n_parameters", "n_iter", "seconds"]].to_dict(orient="records"),
    "exact_seconds_per_iter": float(by_method.loc["exact", "seconds_per_iter"]),
    "particle_seconds_per_iter": float(by_method.loc["particle", "seconds_per_iter"]),
    "exact_iter_to_tol": by_method.loc["exact", "iter_to_tol"],
    "particle_iter_to_tol": by_method.loc["particle", "iter_to_tol"],
    "exact_iter_to_99pct": by_method.loc["exact", "iter_to_99pct"],
    "particle_iter_to_99pct": by_method.loc["particle", "iter_to_99pct"],
    "em": {m: {k: (None if pd.isna(v) else v) for k, v in row.items()}
           for m, row in by_method.to_dict(orient="index").items()},
    "final_n_iter": final_info["n_iter"],
    "final_converged": final_info["converged"],
    "final_seconds_per_iter": final_info["seconds_per_iter"],
    "final_ll_per_step": final.metadata["learning"]["log_likelihood_per_step"],
    "model_path": str(model_path),
    "hazard_correction": None if correction is None else {
        "runs": correction.n_runs, "steps": correction.n_rows, "failures": correction.n_failures,
        "nll_before": correction.nll_before, "nll_after": correction.nll_after,
        "check": None if calibration_check is None else calibration_check.to_dict(orient="records")},
    "saved_model_reproduces_predictions": bool(same),
    "stages_reused": {"structures": bool(reused_structures), "em": bool(reused_em),
                      "final": bool(reused_final)},
}, reports_dir)
