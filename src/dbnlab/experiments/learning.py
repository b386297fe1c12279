"""Learning the navigation DBN (paper §3): EM traces, model selection, the saved model.

- :func:`trace_fit` learns a copy of a template by exact or particle EM and records the
  log-likelihood per iteration, the number of iterations, whether it converged and the time per
  iteration.
- :func:`compare_em` runs both EMs on the same training runs and scores both learned models with
  the exact log-likelihood on the training and the held-out runs.
- :func:`compare_structures` learns every candidate structure (variant x hidden cardinalities)
  on the training runs and scores it on the held-out runs (log-likelihood per step and one-step
  accuracy); :func:`choose_structure` picks the best held-out log-likelihood, breaking
  near-ties by how well the mission status (what the decision layer acts on) is predicted.
- :func:`compare_structures_stage`, :func:`compare_em_stage`, :func:`learn_navigation_stage`:
  the same, as reusable stages (results saved as parquet, JSON and ``.dbn`` files, read back
  by an identical later call instead of being computed again; :mod:`dbnlab.experiments.reuse`).
- :func:`learn_navigation` learns the chosen structure on all runs and
  :func:`save_navigation_model` writes it, with its discretisers in
  ``model.metadata["discretisers"]`` and its confidence counts, atomically to
  ``<data_dir>/models/navigation.dbn`` -- the file the decision layer loads. ``dbnlab learn``
  (:func:`dbnlab.experiments.cli.learn_command`) calls the same functions.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dbnlab.decision.rewards import FAILURE_STATE
from dbnlab.errors import DataError, ModelError, ParameterError
from dbnlab.experiments.crossval import (
    DEFAULT_PRIOR,
    DEFAULT_PSEUDO_COUNT,
    DEFAULT_TOL,
    core_tol,
    mean_over_variables,
    observed_frame,
    pooled_pct,
    run_labels,
    score_predictions,
    select_runs,
    target_variables,
)
from dbnlab.experiments.reuse import code_inputs, frame_digest, jsonable, model_digest
from dbnlab.fileio import loads_json
from dbnlab.learning.hazard import (
    DEFAULT_PENALTY,
    HazardCorrection,
    apply_hazard_correction,
    fit_hazard_correction,
)
from dbnlab.model.data import RUN_COLUMN, encode
from dbnlab.model.dbn import DBN
from dbnlab.stages import reuse_or_build

DATASET_FILE = "navigation.parquet"
"""Name of the discrete navigation dataset in ``<data_dir>/processed/``."""

MODEL_FILE = Path("models") / "navigation.dbn"
"""Where the learned model goes, relative to the data folder."""

DECISION_VARIABLE = "mission_status"
"""The variable whose failures break near-ties between structures (:func:`choose_structure`)."""

TIE_NATS_PER_STEP = 0.05
"""Held-out log-likelihoods per step closer than this are equal in :func:`choose_structure`.
EM's local optima move them by about this much: on the 240-run paper-profile dataset, two EM
seeds of the same structure (4 x 8) gave -11.561 and -11.536 nats per step (``direct-hazard``)
and -11.532 and -11.523 (``direct-sparse``), and another held-out split reversed the order of
the two."""

DEFAULT_VARIANT: str | None = "direct-hazard"
"""Structure variant ``dbnlab learn`` learns by default: notebook 04's choice (it chooses again
at every report) from a grid of 7 variants x n_env {2, 4, 6} x n_state {3, 5, 8} on the
paper-profile dataset (240 runs, seed 2024, 20 % of the runs held out): ``direct-sparse``
6 x 8 has the best held-out log-likelihood, -11.611 nats per step, ``direct-hazard`` 6 x 8
-11.646, within :data:`TIE_NATS_PER_STEP`; on 24 hand-tuned validation navigations of the
train maps, with no failure, ``direct-hazard`` forecasts 7.3 failures and ``direct-sparse``
16.5, so :func:`choose_structure` takes ``direct-hazard``. ``None`` falls back to
:data:`dbnlab.features.structure.DEFAULT_VARIANT`."""

DEFAULT_N_ENV: int | None = 6
"""Cardinality of the hidden environment variable by default (``None``: the structure's)."""

DEFAULT_N_STATE: int | None = 8
"""Cardinality of the hidden state variable by default (``None``: the structure's)."""


# ------------------------------------------------------------------------------------ data
def dataset_paths(data_dir: str | os.PathLike) -> tuple[Path, Path | None]:
    """The dataset parquet and the discretisers JSON of a data folder.

    Accepts the data folder (``<dir>/processed/navigation.parquet``) or the folder written by
    ``dbnlab dataset`` itself (``<dir>/navigation.parquet``). The discretisers file is the
    ``*discretisers*.json`` beside the parquet (``None`` when there is none).
    """
    root = Path(data_dir)
    for folder in (root / "processed", root):
        parquet = folder / DATASET_FILE
        if parquet.is_file():
            found = sorted(folder.glob("*discretiser*.json"))
            return parquet, (found[0] if found else None)
    raise DataError(
        f"no {DATASET_FILE} in {str(root)!r} or {str(root / 'processed')!r}; build it with "
        "`dbnlab dataset` (or notebooks 01-02)"
    )


def load_dataset(data_dir: str | os.PathLike) -> tuple[pd.DataFrame, dict[str, Any] | None]:
    """The discrete navigation dataset and its discretisers (JSON object, or ``None``)."""
    parquet, disc = dataset_paths(data_dir)
    try:
        data = pd.read_parquet(parquet)
    except Exception as err:  # pyarrow raises several types for a corrupt file
        raise DataError(f"{str(parquet)!r}: not a readable parquet file ({err})") from None
    if RUN_COLUMN not in data.columns:
        raise DataError(f"{str(parquet)!r} has no {RUN_COLUMN!r} column")
    if len(data) == 0:
        raise DataError(f"{str(parquet)!r} has no rows")
    try:
        discretisers = loads_json(disc.read_text(encoding="utf-8")) if disc is not None else None
    except (ValueError, UnicodeDecodeError) as err:
        raise DataError(f"{str(disc)!r}: not valid JSON ({err})") from None
    return data, discretisers


def split_runs(runs: Sequence[Any], holdout_fraction: float, *, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(train_runs, heldout_runs)``: a random ``holdout_fraction`` of the runs (at least one)
    held out, deterministic from ``seed``; both keep the given order."""
    runs = np.asarray(list(runs), dtype=object)
    if not 0 < holdout_fraction < 1:
        raise ParameterError(f"holdout_fraction must be in (0, 1), got {holdout_fraction}")
    if len(runs) < 2:
        raise ParameterError(f"holding out runs needs at least 2 runs, the data has {len(runs)}")
    n_test = min(len(runs) - 1, max(1, int(round(holdout_fraction * len(runs)))))
    rng = np.random.default_rng(seed)
    test = np.zeros(len(runs), dtype=bool)
    test[rng.choice(len(runs), size=n_test, replace=False)] = True
    return runs[~test], runs[test]


# ------------------------------------------------------------------------------------ EM
def trace_fit(
    template: DBN,
    data: pd.DataFrame,
    method: str = "exact",
    *,
    rng: np.random.Generator,
    max_iter: int = 30,
    tol: float = DEFAULT_TOL,
    n_init: int = 1,
    n_particles: int = 500,
    pseudo_count: float = DEFAULT_PSEUDO_COUNT,
    prior: str = DEFAULT_PRIOR,
    progress: bool = False,
) -> tuple[DBN, dict[str, Any]]:
    """Learn a copy of ``template`` (random initial CPDs from ``rng``) and time it.

    EM stops after ``max_iter`` iterations or when one gains less than ``tol`` nats per step
    (:func:`~dbnlab.experiments.crossval.core_tol`).

    Returns the learned model and ``{"method", "n_iter", "converged", "seconds",
    "seconds_per_iter", "history"}`` where ``history`` is the model's
    ``log_likelihood_history_`` (one value per iteration; exact for exact EM, the particle
    estimate for particle EM).
    """
    model = template.copy()
    kwargs: dict[str, Any] = dict(method=method, max_iter=max_iter, rng=rng,
                                  tol=core_tol(method, tol, len(data)),
                                  pseudo_count=pseudo_count, progress=progress)
    if method == "particle":
        kwargs["n_particles"] = n_particles
    elif method == "exact":
        kwargs.update(n_init=n_init, init="random", prior=prior)
    else:
        raise ParameterError(f"method must be 'exact' or 'particle', got {method!r}")
    t0 = time.perf_counter()
    model.fit(observed_frame(model, data), **kwargs)
    seconds = time.perf_counter() - t0
    n_iter = int(model.n_iter_) or len(model.log_likelihood_history_)
    info = {
        "method": method,
        "n_iter": n_iter,
        "converged": None if model.converged_ is None else bool(model.converged_),
        "seconds": seconds,
        "seconds_per_iter": seconds / max(n_iter, 1),
        "history": [float(x) for x in model.log_likelihood_history_],
    }
    info["iter_to_tol"] = iterations_to_tolerance(info["history"], len(data), tol)
    info["iter_to_99pct"] = iterations_to_fraction(info["history"], 0.99)
    return model, info


def iterations_to_fraction(history: Sequence[float], fraction: float = 0.99) -> int | None:
    """The first iteration whose log-likelihood has made ``fraction`` of the total gain of the
    run (from the first to the best value of ``history``): when the learning "stabilised"."""
    h = np.asarray(history, dtype=float)
    if len(h) < 2:
        return None
    gain = h.max() - h[0]
    if gain <= 0:
        return 0
    return int(np.flatnonzero(h - h[0] >= fraction * gain)[0])


def iterations_to_tolerance(history: Sequence[float], n_rows: int, tol: float = DEFAULT_TOL) -> int | None:
    """The first iteration after which the log-likelihood gained less than ``tol`` nats per
    step (``None``: it never did within the history). Same rule for both EMs, read off their
    histories (particle EM's history is its noisy estimate)."""
    h = np.asarray(history, dtype=float) / max(n_rows, 1)
    for k in range(1, len(h)):
        if h[k] - h[k - 1] < tol:
            return k
    return None


def per_step_log_likelihood(model: DBN, data: pd.DataFrame) -> float:
    """Exact log-likelihood of ``data`` divided by its number of rows (nats per step)."""
    return float(model.log_likelihood(observed_frame(model, data))) / max(len(data), 1)


def one_step_scores(model: DBN, data: pd.DataFrame, decision_variable: str = DECISION_VARIABLE) -> tuple[float, float]:
    """``(accuracy, decision_ll)``: the mean over the target variables of the one-step accuracy
    (%) of ``predict_next``'s argmax, steps t >= 1 of every run where the variable is observed
    (as Table 1 scores; a variable with no such step is left out, NaN if none has one), and the
    one-step log-likelihood per step (nats) of ``decision_variable`` under ``predict_next``
    (NaN when the model has no such variable), from one call of ``predict_next``."""
    frame = observed_frame(model, data)
    enc = encode(model, frame)
    targets = target_variables(model)
    dist = model.predict_next(frame)
    predicted = np.stack([np.asarray(dist[v]).argmax(axis=1) for v in targets], axis=1)
    actual = enc.values[:, [model.index(v) for v in targets]]
    correct, counted = score_predictions(actual, predicted, enc.starts, enc.lengths)
    accuracy = float(mean_over_variables(pooled_pct(correct.sum(0), counted.sum(0))))
    decision_ll = float("nan")
    if decision_variable in dist:
        rows, codes = _scored_rows(model, enc, decision_variable)
        p = np.asarray(dist[decision_variable])[rows, codes]
        decision_ll = float(np.log(np.maximum(p, 1e-300)).sum() / max(rows.size, 1))
    return accuracy, decision_ll


def _scored_rows(model: DBN, enc: Any, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The rows t >= 1 of every run where ``name`` is observed, and its state codes there."""
    codes = enc.values[:, model.index(name)]
    later = np.ones(len(codes), dtype=bool)
    later[enc.starts] = False
    rows = np.flatnonzero(later & (codes >= 0))
    return rows, codes[rows]


def failure_scores(model: DBN, data: pd.DataFrame, decision_variable: str = DECISION_VARIABLE,
                   failure_state: str = FAILURE_STATE) -> tuple[float, float, int]:
    """How well ``predict_next`` forecasts failures one step ahead, steps t >= 1 of every run:
    ``(fail_ll, expected, observed)``, the Bernoulli log-likelihood per step (nats) of "the
    status becomes ``failure_state`` now", the sum of the predicted failure probabilities and
    the number of failures. The decision layer's projections accumulate exactly this hazard."""
    if decision_variable not in model.observed or failure_state not in model.states(decision_variable):
        raise ModelError(f"the model has no observed variable {decision_variable!r} with a state "
                         f"{failure_state!r}")
    frame = observed_frame(model, data)
    enc = encode(model, frame)
    p_all = np.asarray(model.predict_next(frame)[decision_variable])
    fail = model.states(decision_variable).index(failure_state)
    rows, codes = _scored_rows(model, enc, decision_variable)
    p = np.clip(p_all[rows, fail], 1e-300, 1 - 1e-15)
    y = codes == fail
    ll = float(np.where(y, np.log(p), np.log1p(-p)).sum() / max(rows.size, 1))
    return ll, float(p.sum()), int(y.sum())


def one_step_accuracy(model: DBN, data: pd.DataFrame) -> float:
    """Mean over the target variables of the one-step accuracy (%) of ``predict_next``'s argmax,
    steps t >= 1 of every run (as Table 1 scores)."""
    return one_step_scores(model, data)[0]


def compare_em(
    template: DBN,
    train: pd.DataFrame,
    heldout: pd.DataFrame,
    *,
    seed: int,
    methods: Sequence[str] = ("exact", "particle"),
    max_iter: int | Mapping[str, int] = 30,
    tol: float = DEFAULT_TOL,
    n_particles: int = 500,
    n_jobs: int = 1,
    progress: bool = False,
) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, DBN]]:
    """Exact and particle EM from the same seed on the same runs.

    ``max_iter``: one budget for both, or ``{method: budget}``. ``n_jobs``: worker processes
    over the methods (each has its own seed, so the results do not depend on it; the
    ``seconds`` columns are wall-clock times and do).

    Returns ``history`` (one row per method and iteration: ``method, iteration,
    log_likelihood, log_likelihood_per_step``), ``summary`` (one row per method: ``n_iter,
    converged, seconds, seconds_per_iter, train_ll_per_step, heldout_ll_per_step,
    heldout_accuracy_pct``, the log-likelihoods exact for both methods) and the learned models.
    """
    from dbnlab.parallel import parallel_map

    methods = list(methods)
    seqs = np.random.SeedSequence(seed).spawn(len(methods))
    budgets = dict(max_iter) if isinstance(max_iter, Mapping) else dict.fromkeys(methods, max_iter)
    tasks = [(template, train, heldout, method, seq, int(budgets[method]), tol, n_particles,
              progress and n_jobs == 1) for method, seq in zip(methods, seqs)]
    results = parallel_map(_task_em, tasks, n_jobs=n_jobs, desc="EM", progress=False)
    rows, summary, models = [], [], {}
    for method, (model, info, row) in zip(methods, results):
        models[method] = model
        for k, ll in enumerate(info["history"], 1):
            rows.append({"method": method, "iteration": k, "log_likelihood": ll,
                         "log_likelihood_per_step": ll / len(train)})
        summary.append(row)
    return pd.DataFrame(rows), pd.DataFrame(summary), models


def _task_em(task: tuple[Any, ...]) -> tuple[DBN, dict[str, Any], dict[str, Any]]:
    """One method of :func:`compare_em`: the learned model, its :func:`trace_fit` info and its
    summary row."""
    template, train, heldout, method, seq, budget, tol, n_particles, progress = task
    model, info = trace_fit(template, train, method, rng=np.random.default_rng(seq),
                            max_iter=budget, tol=tol, n_particles=n_particles, progress=progress)
    row = {
        "method": method,
        "n_iter": info["n_iter"],
        "converged": info["converged"],
        "iter_to_tol": info["iter_to_tol"],
        "iter_to_99pct": info["iter_to_99pct"],
        "seconds": info["seconds"],
        "seconds_per_iter": info["seconds_per_iter"],
        "train_ll_per_step": per_step_log_likelihood(model, train),
        "heldout_ll_per_step": per_step_log_likelihood(model, heldout),
        "heldout_accuracy_pct": one_step_accuracy(model, heldout),
    }
    return model, info, row


def navigation_candidates(
    variants: Sequence[str],
    n_env: Sequence[int],
    n_state: Sequence[int],
    *,
    states_from: Any = None,
    rng: np.random.Generator,
) -> dict[str, DBN]:
    """Navigation structures (:func:`dbnlab.features.structure.navigation_model`) for every
    variant and pair of hidden cardinalities, labelled ``"<variant>/env<k>/state<m>"``;
    ``states_from``: the discretisers (JSON) or the dataset, giving the observed state names.
    The metadata records ``variant``, ``n_env``, ``n_state``."""
    from dbnlab.features.structure import navigation_model

    out = {}
    for variant in variants:
        for ke in n_env:
            for ks in n_state:
                model = navigation_model(variant, n_env=int(ke), n_state=int(ks),
                                         states_from=states_from, rng=rng)
                model.metadata.update(variant=variant, n_env=int(ke), n_state=int(ks))
                out[f"{variant}/env{int(ke)}/state{int(ks)}"] = model
    return out


def _task_structure(task: tuple[Any, ...]) -> dict[str, Any]:
    label, template, train, heldout, validation, seq, max_iter, tol, n_init = task
    model, info = trace_fit(template, train, "exact", rng=np.random.default_rng(seq),
                            max_iter=max_iter, tol=tol, n_init=n_init)
    meta = template.metadata
    return {
        "candidate": label,
        "variant": meta.get("variant"),
        "n_env": meta.get("n_env"),
        "n_state": meta.get("n_state"),
        "n_parameters": int(template.n_parameters),
        "train_ll_per_step": per_step_log_likelihood(model, train),
        "heldout_ll_per_step": per_step_log_likelihood(model, heldout),
        **dict(zip(("heldout_accuracy_pct", "heldout_status_ll_per_step"), _scores_or_nan(model, heldout))),
        **dict(zip(("validation_fail_ll_per_step", "validation_expected_fails", "validation_fails"),
                   _failure_or_nan(model, validation))),
        "n_iter": info["n_iter"],
        "converged": info["converged"],
        "seconds": info["seconds"],
    }


def _scores_or_nan(model: DBN, data: pd.DataFrame) -> tuple[float, float]:
    """:func:`one_step_scores`, or NaNs for a structure exact ``predict_next`` cannot handle
    (a hidden variable with a same-slice observed parent: the ``summary`` variant)."""
    try:
        return one_step_scores(model, data)
    except ModelError:
        return float("nan"), float("nan")


def _failure_or_nan(model: DBN, data: pd.DataFrame | None) -> tuple[float, float, float]:
    """:func:`failure_scores` on ``data``, or NaNs without data or for a structure exact
    ``predict_next`` cannot handle."""
    if data is None:
        return float("nan"), float("nan"), float("nan")
    try:
        ll, expected, observed = failure_scores(model, data)
    except ModelError:
        return float("nan"), float("nan"), float("nan")
    return ll, expected, float(observed)


def compare_structures(
    candidates: Mapping[str, DBN],
    train: pd.DataFrame,
    heldout: pd.DataFrame,
    *,
    seed: int,
    max_iter: int = 30,
    tol: float = DEFAULT_TOL,
    n_init: int = 1,
    n_jobs: int = 1,
    progress: bool = False,
    validation: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """Learn every candidate by exact EM on ``train``; score it on ``heldout`` (and, when given,
    on ``validation``: runs of another schedule, :func:`policy_validation`).

    One row per candidate: ``candidate, variant, n_env, n_state, n_parameters,
    train_ll_per_step, heldout_ll_per_step, heldout_accuracy_pct, heldout_status_ll_per_step``
    (:func:`one_step_scores`), ``validation_fail_ll_per_step, validation_expected_fails,
    validation_fails`` (:func:`failure_scores` on ``validation``; NaN without it), ``n_iter,
    converged, seconds``.
    Every candidate gets its own seed from ``SeedSequence(seed).spawn``; parallel over
    candidates (``n_jobs``).
    """
    from dbnlab.parallel import parallel_map

    seqs = np.random.SeedSequence(seed).spawn(len(candidates))
    tasks = [(label, model, train, heldout, validation, seq, max_iter, tol, n_init)
             for (label, model), seq in zip(candidates.items(), seqs)]
    rows = parallel_map(_task_structure, tasks, n_jobs=n_jobs, desc="structures", progress=progress)
    return pd.DataFrame(rows)


def choose_structure(comparison: pd.DataFrame, *, tie_nats: float = TIE_NATS_PER_STEP) -> pd.Series:
    """The row of :func:`compare_structures` to learn and decide with.

    Among the candidates that predict one step ahead exactly (a finite ``heldout_accuracy_pct``;
    Table 1 needs it) when there are any: those whose held-out log-likelihood per step is within
    ``tie_nats`` of the best are equal (EM's local optima move it by about that much, see
    :data:`TIE_NATS_PER_STEP`), and among them the one whose failure forecasts carry over best
    to the validation runs of another schedule (``validation_fail_ll_per_step``,
    :func:`failure_scores` on :func:`policy_validation`'s runs: the hazard the decision layer's
    projections accumulate) wins, or without validation runs the best one-step held-out
    prediction of the mission status (``heldout_status_ll_per_step``); ties: the held-out
    log-likelihood, then fewer parameters."""
    if comparison.empty:
        raise ParameterError("no candidate structure to choose from")
    if not np.isfinite(tie_nats) or tie_nats < 0:
        raise ParameterError(f"tie_nats must be a finite number >= 0, got {tie_nats!r}")
    usable = comparison.loc[comparison["heldout_accuracy_pct"].notna()]
    frame = usable if not usable.empty else comparison
    best = float(frame["heldout_ll_per_step"].max())
    near = frame.loc[frame["heldout_ll_per_step"] >= best - tie_nats]
    keys, ascending = ["heldout_ll_per_step", "n_parameters"], [False, True]
    for column in ("validation_fail_ll_per_step", "heldout_status_ll_per_step"):
        if column in near and near[column].notna().any():
            keys, ascending = [column, *keys], [False, *ascending]
            break
    ranked = near.sort_values(keys, ascending=ascending, kind="stable", na_position="last")
    return ranked.iloc[0]


def policy_validation(
    maps: str | os.PathLike,
    discretisers: Mapping[str, Any],
    *,
    runs: int,
    seed: int,
    schedule: str = "hand-tuned",
    n_jobs: int = 1,
    progress: bool = False,
) -> pd.DataFrame:
    """Discrete observation rows (the dataset's columns) of ``runs`` navigations per map of
    ``maps`` under ``schedule`` (default: the hand-tuned static set), through the features'
    online path with ``discretisers``.

    The training runs all follow the random schedule; the decision layer will run the model
    under other ones, where the parameters stay put. Held-out random runs cannot tell which
    structure's failure hazard carries over; these runs can. Use the train maps: the test maps
    stay unseen."""
    from dbnlab.features.dataset import online_observations
    from dbnlab.navigation.schedules import schedule_factory
    from dbnlab.navigation.sim import simulate_many

    _, logs = simulate_many(maps, int(runs), schedule_factory(schedule), int(seed), n_jobs=n_jobs,
                            progress=progress)
    assert logs is not None
    return pd.concat([online_observations(log, discretisers) for log in logs], ignore_index=True)


CALIBRATION_RUNS = 60
"""``random-static`` navigations per train map that recalibrate the saved model's failure hazard
(:func:`calibrate_hazard`)."""


def calibrate_hazard(
    model: DBN,
    maps: str | os.PathLike,
    discretisers: Mapping[str, Any],
    *,
    runs: int = CALIBRATION_RUNS,
    check_runs: int = 0,
    seed: int,
    penalty: float = DEFAULT_PENALTY,
    n_jobs: int = 1,
    progress: bool = False,
) -> tuple[DBN, HazardCorrection, pd.DataFrame | None]:
    """``(corrected model, correction, check)``: the failure hazard of ``model`` recalibrated on
    ``runs`` navigations per map of ``maps`` that each hold one parameter set drawn uniformly
    (:mod:`dbnlab.learning.hazard`; the decision layer projects candidates held, which the
    random training schedule never does).

    With ``check_runs``, as many more such navigations per map (another seed) are forecast by
    both models: ``check`` has one row per top speed of the held sets, with the failures each
    model's one-step hazard forecasts, the failures that happened and both log-likelihoods of
    those steps. Use the train maps: the test maps stay unseen."""
    if int(runs) < 1:
        raise ParameterError(f"calibration runs must be >= 1 per map, got {runs}")
    ss = np.random.SeedSequence(int(seed)).spawn(2)
    fit_rows = policy_validation(maps, discretisers, runs=int(runs), seed=int(ss[0].generate_state(1)[0]),
                                 schedule="random-static", n_jobs=n_jobs, progress=progress)
    correction = fit_hazard_correction(model, fit_rows, penalty=penalty)
    corrected = apply_hazard_correction(model, correction)
    check = None
    if check_runs:
        rows = policy_validation(maps, discretisers, runs=int(check_runs), seed=int(ss[1].generate_state(1)[0]),
                                 schedule="random-static", n_jobs=n_jobs, progress=progress)
        table = []
        for speed, part in rows.groupby(rows["max_v"].astype(float), sort=True):
            ll_em, fc_em, failures = failure_scores(model, part)
            ll_c, fc_c, _ = failure_scores(corrected, part)
            table.append({"held_max_v": speed, "runs": int(part["run"].nunique()), "failures": failures,
                          "forecast_em": fc_em, "forecast_corrected": fc_c,
                          "fail_ll_per_step_em": ll_em, "fail_ll_per_step_corrected": ll_c})
        check = pd.DataFrame(table)
    return corrected, correction, check


def compare_structures_stage(
    stage_dir: str | os.PathLike,
    candidates: Mapping[str, DBN],
    train: pd.DataFrame,
    heldout: pd.DataFrame,
    *,
    seed: int,
    max_iter: int = 30,
    tol: float = DEFAULT_TOL,
    n_init: int = 1,
    n_jobs: int = 1,
    progress: bool = False,
    force: bool = False,
    validation: pd.DataFrame | None = None,
) -> tuple[pd.DataFrame, bool]:
    """:func:`compare_structures` as a reusable stage: ``(comparison, reused)``.

    Saved as ``structures.parquet`` in ``stage_dir``, keyed by the candidates (labels and
    :func:`~dbnlab.experiments.reuse.model_digest`), both data parts, the EM settings and the
    package code (:mod:`dbnlab.experiments.reuse`); an identical later call reads it back
    (``force``: recompute). The table returned is always the one read back."""
    params = {"stage": "compare_structures",
              "candidates": [[label, model_digest(m)] for label, m in candidates.items()],
              "train": frame_digest(train), "heldout": frame_digest(heldout), "seed": int(seed),
              "max_iter": int(max_iter), "tol": float(tol), "n_init": int(n_init),
              "validation": None if validation is None else frame_digest(validation)}

    def build(folder: Path) -> None:
        table = compare_structures(candidates, train, heldout, seed=seed, max_iter=max_iter,
                                   tol=tol, n_init=n_init, n_jobs=n_jobs, progress=progress,
                                   validation=validation)
        table.to_parquet(folder / "structures.parquet", index=False)

    return reuse_or_build(stage_dir, build, lambda d: pd.read_parquet(d / "structures.parquet"),
                          params=params, inputs=code_inputs(), force=force)


def compare_em_stage(
    stage_dir: str | os.PathLike,
    template: DBN,
    train: pd.DataFrame,
    heldout: pd.DataFrame,
    *,
    seed: int,
    methods: Sequence[str] = ("exact", "particle"),
    max_iter: int | Mapping[str, int] = 30,
    tol: float = DEFAULT_TOL,
    n_particles: int = 500,
    n_jobs: int = 1,
    progress: bool = False,
    force: bool = False,
) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, DBN], bool]:
    """:func:`compare_em` as a reusable stage: ``(history, summary, models, reused)``.

    Saved in ``stage_dir`` as ``history.parquet``, ``summary.parquet`` and one ``.dbn`` file
    per method (``em.json`` lists them), keyed as :func:`compare_structures_stage`."""
    methods = list(methods)
    params = {"stage": "compare_em", "template": model_digest(template),
              "train": frame_digest(train), "heldout": frame_digest(heldout), "seed": int(seed),
              "methods": methods, "max_iter": jsonable(max_iter), "tol": float(tol),
              "n_particles": int(n_particles)}

    def build(folder: Path) -> None:
        history, summary, models = compare_em(template, train, heldout, seed=seed, methods=methods,
                                              max_iter=max_iter, tol=tol, n_particles=n_particles,
                                              n_jobs=n_jobs, progress=progress)
        history.to_parquet(folder / "history.parquet", index=False)
        summary.to_parquet(folder / "summary.parquet", index=False)
        files = {}
        for i, (method, model) in enumerate(models.items()):
            files[method] = f"model-{i}.dbn"
            model.save(folder / files[method])
        (folder / "em.json").write_text(json.dumps({"models": files}, indent=1) + "\n")

    def load(folder: Path) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, DBN]]:
        files = json.loads((folder / "em.json").read_text())["models"]
        return (pd.read_parquet(folder / "history.parquet"),
                pd.read_parquet(folder / "summary.parquet"),
                {m: DBN.load(folder / f) for m, f in files.items()})

    (history, summary, models), reused = reuse_or_build(
        stage_dir, build, load, params=params, inputs=code_inputs(), force=force)
    return history, summary, models, reused


# ------------------------------------------------------------------------------------ final model
def learn_navigation(
    template: DBN,
    data: pd.DataFrame,
    *,
    method: str = "exact",
    seed: int,
    max_iter: int = 30,
    tol: float = DEFAULT_TOL,
    n_init: int = 1,
    n_particles: int = 500,
    discretisers: Mapping[str, Any] | None = None,
    progress: bool = False,
) -> tuple[DBN, dict[str, Any]]:
    """Learn ``template`` on all of ``data`` and attach what the decision layer needs.

    The model's metadata gets ``discretisers`` (the JSON object saved with the dataset),
    ``learning`` (method, seed, iterations, convergence, final log-likelihood per step, runs and
    rows) and keeps the structure's ``variant`` / ``n_env`` / ``n_state``. The confidence counts
    (``model.confidence_counts_``) come from the fit.
    """
    model, info = trace_fit(template, data, method, rng=np.random.default_rng(seed),
                            max_iter=max_iter, tol=tol, n_init=n_init, n_particles=n_particles,
                            progress=progress)
    if discretisers is not None:
        model.metadata["discretisers"] = json.loads(json.dumps(discretisers))
    model.metadata["learning"] = {
        "method": method,
        "seed": int(seed),
        "max_iter": int(max_iter),
        "n_iter": info["n_iter"],
        "converged": info["converged"],
        "n_runs": int(len(run_labels(data))),
        "n_rows": int(len(data)),
        "log_likelihood_per_step": per_step_log_likelihood(model, data),
    }
    return model, info


def learn_navigation_stage(
    stage_dir: str | os.PathLike,
    template: DBN,
    data: pd.DataFrame,
    *,
    method: str = "exact",
    seed: int,
    max_iter: int = 30,
    tol: float = DEFAULT_TOL,
    n_init: int = 1,
    n_particles: int = 500,
    discretisers: Mapping[str, Any] | None = None,
    progress: bool = False,
    force: bool = False,
) -> tuple[DBN, dict[str, Any], bool]:
    """:func:`learn_navigation` as a reusable stage: ``(model, info, reused)``.

    Saved in ``stage_dir`` as ``model.dbn`` and ``info.json``, keyed by the template, the data,
    the settings, the discretisers and the package code (as :func:`compare_structures_stage`);
    the model returned is always the one read back from ``model.dbn``, so the model file saved
    from it is the same whether the stage was reused or recomputed."""
    params = {"stage": "learn_navigation", "template": model_digest(template),
              "data": frame_digest(data), "method": method, "seed": int(seed),
              "max_iter": int(max_iter), "tol": float(tol), "n_init": int(n_init),
              "n_particles": int(n_particles), "discretisers": jsonable(discretisers)}

    def build(folder: Path) -> None:
        model, info = learn_navigation(template, data, method=method, seed=seed,
                                       max_iter=max_iter, tol=tol, n_init=n_init,
                                       n_particles=n_particles, discretisers=discretisers,
                                       progress=progress)
        model.save(folder / "model.dbn")
        (folder / "info.json").write_text(json.dumps(jsonable(info), indent=1) + "\n")

    def load(folder: Path) -> tuple[DBN, dict[str, Any]]:
        return DBN.load(folder / "model.dbn"), json.loads((folder / "info.json").read_text())

    (model, info), reused = reuse_or_build(stage_dir, build, load, params=params,
                                           inputs=code_inputs(), force=force)
    return model, info, reused


def save_navigation_model(model: DBN, path: str | os.PathLike) -> Path:
    """Write ``model`` to ``path`` atomically (:meth:`DBN.save`: a temporary file beside it, then
    a rename)."""
    path = Path(path)
    model.save(path)
    return path


def default_template(
    variant: str | None = None,
    n_env: int | None = None,
    n_state: int | None = None,
    *,
    states_from: Any = None,
    rng: np.random.Generator,
) -> DBN:
    """The navigation structure learned by default (:data:`DEFAULT_VARIANT`,
    :data:`DEFAULT_N_ENV`, :data:`DEFAULT_N_STATE` unless given; the structure module's own
    defaults where those are ``None``). ``states_from``: discretisers (JSON) or the dataset."""
    from dbnlab.features import structure

    variant = variant or DEFAULT_VARIANT or structure.DEFAULT_VARIANT
    n_env = int(n_env or DEFAULT_N_ENV or structure.N_ENV)
    n_state = int(n_state or DEFAULT_N_STATE or structure.N_STATE)
    model = structure.navigation_model(variant, n_env=n_env, n_state=n_state,
                                       states_from=states_from, rng=rng)
    model.metadata.update(variant=variant, n_env=n_env, n_state=n_state)
    return model


def dataset_times(data_dir: str | os.PathLike, data: pd.DataFrame) -> pd.Series | None:
    """The time ``t`` (s) of every row of the dataset, from the ``features.parquet`` written
    beside it (same rows, same order), or ``None`` when it is missing or does not line up."""
    parquet, _ = dataset_paths(data_dir)
    path = parquet.with_name("features.parquet")
    if not path.is_file():
        return None
    feats = pd.read_parquet(path, columns=[RUN_COLUMN, "t"])
    if len(feats) != len(data) or not np.array_equal(
        feats[RUN_COLUMN].astype(str).to_numpy(), data[RUN_COLUMN].astype(str).to_numpy()
    ):
        return None
    return pd.Series(feats["t"].to_numpy(float), index=data.index, name="t")


def heldout_split(data: pd.DataFrame, holdout_fraction: float, *, seed: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``(train, heldout)`` rows of ``data`` by :func:`split_runs`."""
    train_runs, test_runs = split_runs(run_labels(data), holdout_fraction, seed=seed)
    return select_runs(data, train_runs), select_runs(data, test_runs)


WALL_CLOCK: tuple[str, ...] = ("seconds", "seconds_per_iter")
"""Columns of measured wall-clock time in the comparison tables (notebook 04 writes them apart,
in ``learning_timings``, so that its other tables are functions of the data and the seed)."""


def timings_table(comparison: pd.DataFrame, em_summary: pd.DataFrame,
                  final_info: Mapping[str, Any] | None = None) -> pd.DataFrame:
    """Wall-clock seconds (in all and per EM iteration) of every structure candidate
    (:func:`compare_structures`), every EM of :func:`compare_em` and the final model: one row
    each, ``step, n_iter, seconds, seconds_per_iter``."""
    rows = [{"step": f"structure {r['candidate']}", "n_iter": int(r["n_iter"]),
             "seconds": float(r["seconds"]),
             "seconds_per_iter": float(r["seconds"]) / max(int(r["n_iter"]), 1)}
            for r in comparison.to_dict(orient="records")]
    rows += [{"step": f"{r['method']} EM", "n_iter": int(r["n_iter"]),
              "seconds": float(r["seconds"]), "seconds_per_iter": float(r["seconds_per_iter"])}
             for r in em_summary.to_dict(orient="records")]
    if final_info is not None:
        rows.append({"step": "final model", "n_iter": int(final_info["n_iter"]),
                     "seconds": float(final_info["seconds"]),
                     "seconds_per_iter": float(final_info["seconds_per_iter"])})
    return pd.DataFrame(rows, columns=["step", "n_iter", "seconds", "seconds_per_iter"])


def plot_em_history(history: pd.DataFrame, summary: pd.DataFrame | None = None) -> Any:
    """Log-likelihood per step against the EM iteration, one line per method."""
    import matplotlib.pyplot as plt

    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(11, 4))
    names = {"exact": "exact EM (exact log-likelihood)",
             "particle": "particle EM (its particle estimate)"}
    for method, part in history.groupby("method", sort=False):
        label = names.get(str(method), str(method))
        if summary is not None:
            row = summary.loc[summary["method"] == method]
            if not row.empty:
                label = f"{label}, {row['seconds_per_iter'].iloc[0]:.2f} s/iter"
        # the history's first value is the random initial model: 0 iterations done
        done = part["iteration"].to_numpy() - 1
        for a in (ax, zoom):
            a.plot(done, part["log_likelihood_per_step"], marker="o", ms=3, label=label)
    for a in (ax, zoom):
        a.set_xlabel("EM iterations done (0: the random initial CPDs)")
    ax.set_ylabel("training log-likelihood per step (nats)")
    ax.set_title("EM on the navigation data")
    ax.legend(fontsize=8)
    later = history.loc[history["iteration"] > 2, "log_likelihood_per_step"]
    if len(later):
        lo, hi = float(later.min()), float(later.max())
        pad = max(0.05 * (hi - lo), 1e-3)
        zoom.set_ylim(lo - pad, hi + pad)
        zoom.set_xlim(left=1.5)
    zoom.set_title("the same after two iterations (y zoomed)")
    fig.tight_layout()
    return fig


def plot_structures(comparison: pd.DataFrame, *, chosen: str | None = None,
                    tie_nats: float = TIE_NATS_PER_STEP) -> Any:
    """Held-out log-likelihood per step of every candidate structure, best at the top, coloured
    by structure variant; the band of ``tie_nats`` below the best (candidates counted as equal)
    is shaded and ``chosen`` (a candidate name) is marked."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    frame = comparison.sort_values("heldout_ll_per_step", ascending=False).reset_index(drop=True)
    variants = list(dict.fromkeys(comparison["variant"])) if "variant" in comparison else []
    colour = {v: f"C{i % 10}" for i, v in enumerate(variants)}
    fig, ax = plt.subplots(figsize=(7.5, 0.2 * len(frame) + 1.6))
    y = np.arange(len(frame))
    ll = frame["heldout_ll_per_step"].to_numpy(float)
    best = float(np.nanmax(ll)) if len(ll) else 0.0
    ax.axvspan(best - tie_nats, best, color="0.9", zorder=0)
    ax.scatter(ll, y, c=[colour.get(v, "C0") for v in frame.get("variant", [""] * len(frame))], s=18,
               zorder=2)
    if chosen is not None and (frame["candidate"] == chosen).any():
        k = int(np.flatnonzero(frame["candidate"].to_numpy() == chosen)[0])
        ax.scatter([ll[k]], [k], marker="*", s=160, facecolor="none", edgecolor="black", zorder=3)
    ax.set_yticks(y, frame["candidate"], fontsize=6)
    ax.invert_yaxis()
    ax.set_xlabel("held-out log-likelihood per step (nats, higher is better)")
    ax.set_title("structure variants x hidden cardinalities (envN/stateM: N and M hidden states)",
                 fontsize=9)
    handles = [Line2D([], [], marker="o", ls="", color=c, label=v) for v, c in colour.items()]
    handles.append(Patch(color="0.9", label=f"within {tie_nats:g} nats/step of the best (tied)"))
    if chosen is not None:
        handles.append(Line2D([], [], marker="*", ls="", mfc="none", mec="black", ms=11,
                              label=f"chosen: {chosen}"))
    ax.legend(handles=handles, fontsize=7, loc="upper left")
    ax.grid(axis="x", color="0.85", lw=0.5)
    fig.tight_layout()
    return fig
