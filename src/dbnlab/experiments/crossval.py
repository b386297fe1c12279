"""n-fold cross-validation over runs of one-step-ahead prediction (Table 1, paper §5.1).

The runs of a data set are split into ``n_folds`` folds (:func:`make_folds`): every run lies in
exactly one test fold, never in both the training and the test part of a fold, and the split is a
deterministic function of the seed. In every fold each predictor is trained on the training runs
and, at every step t >= 1 of every test run, predicts the value at t of each *target* variable (the
observed variables that are not roots, i.e. not the control parameters) from the rows before t of
its run and the root variables at t. A prediction is correct when it equals the value observed at
t; steps where the target is missing are not scored, and the first step of a run (nothing before
it) is not scored for any predictor.

Predictors (each with ``fit(train, rng=...)`` and ``predict(test) -> {variable: (T,) codes}``):

- :class:`SameAsBefore` -- the paper's baseline: the value at t-1.
- :class:`DBNPredictor` -- a DBN with hidden variables learned by EM (exact or particle); the
  argmax of ``model.predict_next``.
- :class:`NoHiddenDBN` -- the same observed variables without hidden ones, each target given its
  own previous value and its observed parents, learned by counting (fully observed MLE).
- :class:`FlatHMM` -- one hidden variable of ``n_states`` states on which every target depends, as
  in the HMM approach of the paper's reference [22], learned by exact EM.
- :class:`ClassifierPredictor` -- one scikit-learn classifier per target on the observed row at
  t-1 and the root variables at t (one-hot).
- :class:`HistoryPredictor` -- gradient-boosted trees per target on the observed rows at t-1 ...
  t-``lags`` and the root variables at t: a discriminative reference with more history than
  any first-order model reads directly, to tell what the data allow from what a model misses.

:func:`cross_validate` runs every predictor in the same folds (parallel over folds with joblib)
and returns a :class:`CVResult` holding, per predictor, the number of correct predictions and of
scored steps per run and target variable: shape ``(R, V)``. Accuracies pool the steps of all
runs; :func:`bootstrap_accuracy` resamples runs for intervals.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dbnlab.errors import DataError, ParameterError
from dbnlab.model.data import MISSING, RUN_COLUMN, encode, previous_codes
from dbnlab.model.dbn import DBN, Variable
from dbnlab.parallel import parallel_map

HMM_STATE = "hmm_state"
"""Name of the hidden variable of :func:`flat_hmm_model`."""


# ------------------------------------------------------------------------------------ folds
def run_labels(data: pd.DataFrame) -> np.ndarray:
    """``(R,)`` the run labels of ``data`` in order of first appearance (one run if no column)."""
    if RUN_COLUMN not in data.columns:
        return np.array([0], dtype=object)
    return np.asarray(pd.unique(data[RUN_COLUMN]), dtype=object)


def make_folds(runs: Sequence[Any], n_folds: int, *, seed: int) -> list[np.ndarray]:
    """Split run labels into ``n_folds`` test folds.

    The runs are permuted by ``np.random.default_rng(seed)`` and cut into ``n_folds`` nearly equal
    consecutive blocks, so that every run is in exactly one fold and the split depends only on
    ``(runs, n_folds, seed)``. Returns a list of ``n_folds`` arrays of run labels, each sorted in
    the order the runs were given.
    """
    runs = np.asarray(list(runs), dtype=object)
    if len(set(runs.tolist())) != len(runs):
        raise ParameterError("run labels passed to make_folds must be distinct")
    if not isinstance(n_folds, int | np.integer) or n_folds < 2:
        raise ParameterError(f"n_folds must be an integer >= 2, got {n_folds!r}")
    if n_folds > len(runs):
        raise ParameterError(
            f"n_folds={n_folds} is more than the {len(runs)} runs of the data; every fold needs "
            "at least one test run"
        )
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(runs))
    folds = []
    for block in np.array_split(perm, n_folds):
        folds.append(runs[np.sort(block)])
    return folds


def select_runs(data: pd.DataFrame, runs: Sequence[Any]) -> pd.DataFrame:
    """The rows of ``data`` whose run is in ``runs``, in the data's order (index kept)."""
    mask = data[RUN_COLUMN].isin(list(runs)).to_numpy()
    return data.loc[mask]


# ------------------------------------------------------------------------------------ targets
def target_variables(model: DBN) -> tuple[str, ...]:
    """The observed variables that are not roots (the 14 scored in Table 1), in model order."""
    roots = set(model.roots)
    return tuple(n for n in model.observed if n not in roots)


def observed_frame(model: DBN, data: pd.DataFrame) -> pd.DataFrame:
    """``data`` restricted to the ``run`` column and the observed variables of ``model``."""
    missing = [n for n in model.observed if n not in data.columns]
    if missing:
        raise DataError(f"the data has no column(s) {missing} for observed variables of the model")
    cols = ([RUN_COLUMN] if RUN_COLUMN in data.columns else []) + list(model.observed)
    return data[cols]


def same_as_before_accuracy(data: pd.DataFrame, variables: Sequence[str]) -> pd.Series:
    """Percentage of steps t >= 1 where each variable equals its value at t-1 (pandas, direct).

    Independent of the encoded path used by :class:`SameAsBefore`; the two must agree. Steps
    where the value at t is missing are skipped; a missing value at t-1 counts as wrong; NaN for
    a variable without a scored step.
    """
    out = {}
    runs = data[RUN_COLUMN] if RUN_COLUMN in data.columns else pd.Series(0, index=data.index)
    first = (runs.groupby(runs, sort=False).cumcount() == 0).to_numpy()
    for v in variables:
        col = data[v].astype(object)
        prev = col.groupby(runs, sort=False).shift(1)
        known = col.notna().to_numpy()
        prev_known = prev.notna().to_numpy()
        scored = known & ~first
        equal = np.zeros(len(col), dtype=bool)
        both = scored & prev_known
        equal[both] = col.to_numpy()[both] == prev.to_numpy()[both]
        n = int(scored.sum())
        out[v] = 100.0 * equal.sum() / n if n else np.nan
    return pd.Series(out, name="same_as_before_pct")


# ------------------------------------------------------------------------------------ predictors
class SameAsBefore:
    """The paper's baseline: predict that every variable keeps its value of t-1."""

    name = "same_as_before"

    def __init__(self, template: DBN) -> None:
        self.template = template

    def fit(self, train: pd.DataFrame, *, rng: np.random.Generator) -> SameAsBefore:
        return self

    def predict(self, test: pd.DataFrame) -> dict[str, np.ndarray]:
        enc = encode(self.template, observed_frame(self.template, test))
        prev = previous_codes(enc.values, enc.starts)
        return {v: prev[:, self.template.index(v)] for v in target_variables(self.template)}


DEFAULT_PRIOR: str = "backoff"
"""Dirichlet prior of the navigation models learned by exact EM or counting (the DBN and
no-hidden predictors, notebook 04, ``dbnlab learn``): :func:`dbnlab.learning.em.backoff_weights`.
A CPD row that the training data never reached then predicts the variable's own persistence
instead of a uniform guess. On the paper-profile data (5-fold cross-validation) the uniform
prior left such rows guessing the first state: ``mission_status``, with its mission-progress,
speed-cap and ND-situation parents, fell 1.9 points below same-as-before; with this prior it
ties it, and the other variables keep their accuracy."""

DEFAULT_PSEUDO_COUNT: float = 0.25
"""Dirichlet weight per CPD entry (on average) of :data:`DEFAULT_PRIOR`: a total of ``0.25 K``
per row of a variable with K states. With 1.0 the persistence pull of the back-off prior cost
the DBN its gain on ``goal_delta`` (rows split by the hidden state are sparse)."""

DEFAULT_TOL: float = 1e-3
"""EM stops when an iteration gains less than this (see :func:`core_tol`)."""


def core_tol(method: str, tol: float, n_rows: int) -> float:
    """The ``tol`` handed to ``model.fit``: experiments state it in nats per step; exact EM's
    monitor takes the absolute gain of the whole objective (``tol * n_rows``), particle EM its
    gain relative to ``|log L|`` (``tol`` nats per step at ~10 nats per step: ``tol / 10``)."""
    return tol * n_rows if method == "exact" else tol / 10.0


def _distributions(model: DBN, test: pd.DataFrame, targets: Sequence[str]) -> dict[str, np.ndarray]:
    dist = model.predict_next(observed_frame(model, test))
    return {v: np.asarray(dist[v]) for v in targets}


def _argmax(dist: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {v: d.argmax(axis=1).astype(np.int64) for v, d in dist.items()}


class DBNPredictor:
    """A DBN with the template's structure learned by EM from random initial CPDs.

    ``method``: ``"exact"`` or ``"particle"`` (``model.fit``). Prediction: the argmax of
    ``model.predict_next`` (the run so far and the root variables at t).
    """

    def __init__(
        self,
        template: DBN,
        *,
        name: str = "dbn",
        method: str = "exact",
        max_iter: int = 30,
        tol: float = DEFAULT_TOL,
        n_init: int = 1,
        pseudo_count: float = DEFAULT_PSEUDO_COUNT,
        prior: str | None = None,
        n_particles: int = 500,
    ) -> None:
        self.template = template
        self.prior = prior
        self.name = name
        self.method = method
        self.max_iter = max_iter
        self.tol = tol
        self.n_init = n_init
        self.pseudo_count = pseudo_count
        self.n_particles = n_particles

    def fit(self, train: pd.DataFrame, *, rng: np.random.Generator) -> DBNPredictor:
        model = self.template.copy()
        # learned here from scratch: a correction fitted to the saved model does not apply
        model.metadata.pop("hazard_correction", None)
        kwargs: dict[str, Any] = dict(
            method=self.method, max_iter=self.max_iter,
            tol=core_tol(self.method, self.tol, len(train)),
            pseudo_count=self.pseudo_count, rng=rng,
        )
        if self.method == "exact":
            kwargs["prior"] = self.prior or DEFAULT_PRIOR
        if self.method == "particle":
            kwargs["n_particles"] = self.n_particles
        else:
            kwargs.update(n_init=self.n_init, init="random")
        self.model_ = model.fit(observed_frame(model, train), **kwargs)
        return self

    def predict_distribution(self, test: pd.DataFrame) -> dict[str, np.ndarray]:
        """``{target: (T, cardinality)}`` one-step-ahead distributions (``predict_next``)."""
        return _distributions(self.model_, test, target_variables(self.template))

    def predict(self, test: pd.DataFrame) -> dict[str, np.ndarray]:
        return _argmax(self.predict_distribution(test))


def no_hidden_model(template: DBN) -> DBN:
    """The template's observed variables without its hidden ones (the counting baseline).

    Every target variable takes as parents its own previous value, the root variables that are
    its parents in the template (same lag), and its other observed parents of the template moved
    to the previous slice (so that a prediction at t needs nothing of slice t but the roots).
    Roots keep no parents.
    """
    roots = set(template.roots)
    hidden = set(template.hidden)
    parents: dict[str, list[tuple[str, int]]] = {}
    for v in template.observed:
        if v in roots:
            parents[v] = []
            continue
        refs: list[tuple[str, int]] = [(v, 1)]
        for p, lag in template.parents[v]:
            if p in hidden:
                continue
            ref = (p, lag) if p in roots else (p, 1)
            if ref not in refs:
                refs.append(ref)
        parents[v] = refs
    variables = [template.variable(v) for v in template.observed]
    return DBN(variables, parents, metadata={"baseline": "no_hidden"})


class NoHiddenDBN:
    """Counting MLE (Dirichlet pseudo-counts) of :func:`no_hidden_model`; argmax of
    ``predict_next``."""

    name = "no_hidden"

    def __init__(self, template: DBN, *, pseudo_count: float = DEFAULT_PSEUDO_COUNT,
                 prior: str | None = None) -> None:
        self.template = template
        self.pseudo_count = pseudo_count
        self.prior = prior or DEFAULT_PRIOR

    def fit(self, train: pd.DataFrame, *, rng: np.random.Generator) -> NoHiddenDBN:
        from dbnlab.learning.counting import fit_counts

        model = no_hidden_model(self.template)
        self.model_ = fit_counts(model, observed_frame(model, train), pseudo_count=self.pseudo_count,
                                 prior=self.prior)
        return self

    def predict_distribution(self, test: pd.DataFrame) -> dict[str, np.ndarray]:
        """``{target: (T, cardinality)}`` one-step-ahead distributions (``predict_next``)."""
        return _distributions(self.model_, test, target_variables(self.template))

    def predict(self, test: pd.DataFrame) -> dict[str, np.ndarray]:
        return _argmax(self.predict_distribution(test))


def flat_hmm_model(template: DBN, n_states: int = 20) -> DBN:
    """A flat HMM on the template's observed variables: one hidden variable ``hmm_state`` of
    ``n_states`` states, depending on its previous value; every target depends on it alone; the
    roots stay parentless (the HMM has no inputs)."""
    if n_states < 1:
        raise ParameterError(f"the flat HMM needs at least one hidden state, got {n_states}")
    roots = set(template.roots)
    variables = [Variable.with_cardinality(HMM_STATE, n_states, hidden=True)]
    variables += [template.variable(v) for v in template.observed]
    parents: dict[str, list[tuple[str, int]]] = {HMM_STATE: [(HMM_STATE, 1)]}
    for v in template.observed:
        parents[v] = [] if v in roots else [(HMM_STATE, 0)]
    return DBN(variables, parents, metadata={"baseline": "flat_hmm"})


class FlatHMM(DBNPredictor):
    """:func:`flat_hmm_model` learned by exact EM; argmax of ``predict_next``."""

    def __init__(self, template: DBN, *, n_states: int = 20, max_iter: int = 30,
                 tol: float = DEFAULT_TOL, pseudo_count: float = 1.0) -> None:
        super().__init__(flat_hmm_model(template, n_states), name="flat_hmm", method="exact",
                         max_iter=max_iter, tol=tol, pseudo_count=pseudo_count)
        self.targets = target_variables(template)

    def predict_distribution(self, test: pd.DataFrame) -> dict[str, np.ndarray]:
        return _distributions(self.model_, test, self.targets)


class ClassifierPredictor:
    """One scikit-learn classifier per target variable.

    Features of step t: the one-hot encoded observed row at t-1 (every observed variable, the
    roots included) and the one-hot root variables at t. Default classifier: multinomial logistic
    regression (L2, C = 1). ``make_classifier`` builds a fresh estimator per target.
    """

    name = "classifier"

    def __init__(self, template: DBN, *, make_classifier: Callable[[], Any] | None = None) -> None:
        self.template = template
        self.make_classifier = make_classifier or _default_classifier

    def _features(self, test: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``X`` float ``(T, F)``, ``codes`` ``(T, n_vars)``, ``valid`` bool ``(T,)`` (t >= 1)."""
        model = self.template
        enc = encode(model, observed_frame(model, test))
        codes = enc.values
        prev = previous_codes(codes, enc.starts)
        blocks = []
        for v in model.observed:
            blocks.append(_one_hot(prev[:, model.index(v)], model.cardinality(v)))
        for r in model.roots:
            blocks.append(_one_hot(codes[:, model.index(r)], model.cardinality(r)))
        valid = np.ones(len(codes), dtype=bool)
        valid[enc.starts] = False
        return np.concatenate(blocks, axis=1), codes, valid

    def fit(self, train: pd.DataFrame, *, rng: np.random.Generator) -> ClassifierPredictor:
        X, codes, valid = self._features(train)
        self.models_: dict[str, Any] = {}
        for v in target_variables(self.template):
            y = codes[:, self.template.index(v)]
            keep = valid & (y != MISSING)
            classes = np.unique(y[keep])
            if classes.size == 0:
                self.models_[v] = 0
            elif classes.size == 1:
                self.models_[v] = int(classes[0])
            else:
                self.models_[v] = self.make_classifier().fit(X[keep], y[keep])
        return self

    def predict(self, test: pd.DataFrame) -> dict[str, np.ndarray]:
        X, _, _ = self._features(test)
        out = {}
        for v, clf in self.models_.items():
            if isinstance(clf, int):
                out[v] = np.full(len(X), clf, dtype=np.int64)
            else:
                out[v] = np.asarray(clf.predict(X), dtype=np.int64)
        return out


class HistoryPredictor(ClassifierPredictor):
    """Gradient-boosted trees per target variable on a few steps of history.

    Features of step t: the state codes of every observed variable at t-1, ..., t-``lags``
    (missing before the start of the run) and of the root variables at t, all categorical.
    Classifier: scikit-learn's ``HistGradientBoostingClassifier`` (``max_iter`` boosting
    rounds, no early stopping, a fixed ``random_state`` for the binning subsample of data sets
    beyond 200,000 rows), so that it is a deterministic function of the training runs.
    """

    name = "history"

    def __init__(self, template: DBN, *, lags: int = 3, max_iter: int = 30) -> None:
        if int(lags) < 1:
            raise ParameterError(f"lags must be >= 1, got {lags}")
        if int(max_iter) < 1:
            raise ParameterError(f"max_iter must be >= 1, got {max_iter}")
        self.lags = int(lags)
        self.max_iter = int(max_iter)
        super().__init__(template, make_classifier=self._trees)

    def _trees(self) -> Any:
        from sklearn.ensemble import HistGradientBoostingClassifier

        n_features = self.lags * len(self.template.observed) + len(self.template.roots)
        return HistGradientBoostingClassifier(
            max_iter=self.max_iter, categorical_features=np.ones(n_features, dtype=bool),
            early_stopping=False, random_state=0,
        )

    def _features(self, test: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``X`` float ``(T, lags * n_observed + n_roots)`` (NaN: missing), ``codes``
        ``(T, n_vars)``, ``valid`` bool ``(T,)`` (t >= 1)."""
        model = self.template
        enc = encode(model, observed_frame(model, test))
        codes = enc.values
        obs = [model.index(v) for v in model.observed]
        blocks, prev = [], codes
        for _ in range(self.lags):
            prev = previous_codes(prev, enc.starts)
            blocks.append(prev[:, obs])
        blocks.append(codes[:, [model.index(r) for r in model.roots]])
        X = np.concatenate(blocks, axis=1).astype(float)
        X[X < 0] = np.nan
        valid = np.ones(len(codes), dtype=bool)
        valid[enc.starts] = False
        return X, codes, valid


def _default_classifier() -> Any:
    from sklearn.linear_model import LogisticRegression

    # lbfgs, with room to converge: in the report's 10 folds (2 workers, one BLAS thread each)
    # it takes 58 s of CPU against newton-cholesky's 180 s, whose Hessian grows with the
    # square of features x classes, and its accuracies differ by 0.03 points at most
    return LogisticRegression(C=1.0, solver="lbfgs", max_iter=300)


def _one_hot(codes: np.ndarray, card: int) -> np.ndarray:
    """float ``(T, card)``; an all-zero row where the code is missing."""
    out = np.zeros((len(codes), card))
    ok = codes >= 0
    out[np.flatnonzero(ok), codes[ok]] = 1.0
    return out


# ------------------------------------------------------------------------------------ scoring
def per_scored_step(total: np.ndarray, counted: np.ndarray) -> np.ndarray:
    """``total / counted`` elementwise, NaN where nothing was counted: a variable without a
    scored step has no accuracy or loss (not 0)."""
    total, counted = np.asarray(total, dtype=float), np.asarray(counted, dtype=float)
    return np.where(counted > 0, total / np.where(counted > 0, counted, 1.0), np.nan)


def pooled_pct(hits: np.ndarray, counted: np.ndarray) -> np.ndarray:
    """Accuracy in percent, ``100 * hits / counted``, NaN where nothing was counted."""
    return per_scored_step(100.0 * np.asarray(hits, dtype=float), counted)


def mean_over_variables(pct: np.ndarray) -> np.ndarray:
    """Mean over the last axis of the entries that are not NaN; NaN where all are."""
    known = ~np.isnan(pct)
    k = known.sum(axis=-1)
    return np.where(k > 0, np.where(known, pct, 0.0).sum(axis=-1) / np.maximum(k, 1), np.nan)


def score_predictions(
    actual: np.ndarray, predicted: np.ndarray, starts: np.ndarray, lengths: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-run counts of correct predictions and of scored steps.

    ``actual``, ``predicted``: int ``(T, V)`` state codes (``-1``: missing / no prediction);
    ``starts``, ``lengths``: ``(R,)``. A step is scored when it is not the first of its run and
    its actual value is known; a missing prediction is wrong. Returns ``correct`` and
    ``counted``, int64 ``(R, V)``.
    """
    scored = actual != MISSING
    scored[starts] = False
    hit = scored & (predicted == actual)
    run_of_row = np.repeat(np.arange(len(starts)), lengths)
    correct = np.zeros((len(starts), actual.shape[1]), dtype=np.int64)
    counted = np.zeros_like(correct)
    np.add.at(correct, run_of_row, hit.astype(np.int64))
    np.add.at(counted, run_of_row, scored.astype(np.int64))
    return correct, counted


def change_steps(actual: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """bool ``(T, V)``: steps whose value differs from the known value at t-1 of the same run
    (where same-as-before is wrong by construction)."""
    prev = previous_codes(actual, starts)
    return (actual != MISSING) & (prev != MISSING) & (actual != prev)


def log_probability(
    dist: np.ndarray, actual: np.ndarray, starts: np.ndarray, lengths: np.ndarray
) -> np.ndarray:
    """Per-run sum over scored steps of ``log P(actual)`` under one-step distributions.

    ``dist``: ``(T, V, K)`` (padded over K) or a list of ``V`` arrays ``(T, K_v)``; ``actual``
    int ``(T, V)``. Steps scored as in :func:`score_predictions`. Returns float ``(R, V)``;
    probabilities are floored at 1e-300.
    """
    scored = actual != MISSING
    scored[starts] = False
    n_rows, n_vars = actual.shape
    logp = np.zeros((n_rows, n_vars))
    for j in range(n_vars):
        d = np.asarray(dist[j])
        rows = np.flatnonzero(scored[:, j])
        logp[rows, j] = np.log(np.maximum(d[rows, actual[rows, j]], 1e-300))
    run_of_row = np.repeat(np.arange(len(starts)), lengths)
    out = np.zeros((len(starts), n_vars))
    np.add.at(out, run_of_row, logp)
    return out


@dataclasses.dataclass
class CVResult:
    """Outcome of :func:`cross_validate`.

    Attributes
    ----------
    variables
        The ``V`` target variables, in column order.
    runs
        ``(R,)`` run labels, in the data's order.
    fold
        int ``(R,)`` the test fold of each run.
    correct
        ``{predictor: int (R, V)}`` correct one-step predictions per run and variable.
    counted
        int ``(R, V)`` scored steps per run and variable (the same for every predictor).
    seconds
        ``{predictor: (n_folds,)}`` fit + predict wall time per fold.
    info
        ``{predictor: [per-fold dict]}`` e.g. EM iterations.
    changed_correct
        ``{predictor: int (R, V)}`` correct predictions at steps where the value changed.
    changed_counted
        int ``(R, V)`` scored steps where the value changed.
    log_prob
        ``{predictor: float (R, V)}`` summed ``log P(actual)`` for the predictors that give
        distributions (the DBN-based ones).
    """

    variables: tuple[str, ...]
    runs: np.ndarray
    fold: np.ndarray
    correct: dict[str, np.ndarray]
    counted: np.ndarray
    seconds: dict[str, np.ndarray]
    info: dict[str, list[dict[str, Any]]]
    changed_correct: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    changed_counted: np.ndarray | None = None
    log_prob: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)

    @property
    def predictors(self) -> tuple[str, ...]:
        return tuple(self.correct)

    def accuracy(self) -> pd.DataFrame:
        """Percentages, one row per variable, one column per predictor (steps of all runs
        pooled; NaN for a variable without a scored step)."""
        counted = self.counted.sum(axis=0)
        data = {p: pooled_pct(c.sum(axis=0), counted) for p, c in self.correct.items()}
        return pd.DataFrame(data, index=pd.Index(self.variables, name="variable"))

    def change_accuracy(self) -> pd.DataFrame:
        """Per variable: ``changed_pct`` (share of scored steps whose value changed) and every
        predictor's accuracy (%) on those steps (same-as-before: 0 by construction); NaN where
        there is no such step."""
        if self.changed_counted is None:
            raise ValueError("this cross-validation kept no change-step counts")
        counted = self.counted.sum(axis=0)
        changed = self.changed_counted.sum(axis=0)
        data = {"changed_pct": pooled_pct(changed, counted)}
        for p, c in self.changed_correct.items():
            data[p] = pooled_pct(c.sum(axis=0), changed)
        return pd.DataFrame(data, index=pd.Index(self.variables, name="variable"))

    def log_loss(self) -> pd.DataFrame:
        """Mean negative log-probability (nats per step) of the actual values, per variable,
        for the predictors that give distributions (lower is better; NaN for a variable without
        a scored step)."""
        counted = self.counted.sum(axis=0)
        data = {p: per_scored_step(-lp.sum(axis=0), counted) for p, lp in self.log_prob.items()}
        return pd.DataFrame(data, index=pd.Index(self.variables, name="variable"))

    # -------------------------------------------------------------- files
    def save(self, folder: str | os.PathLike) -> Path:
        """Write ``cv.json`` (variables, run labels, predictors, per-fold info) and ``cv.npz``
        (every array; ``allow_pickle=False``) into ``folder``, each atomically; returns it."""
        from dbnlab.experiments.reuse import jsonable
        from dbnlab.fileio import atomic_write, atomic_write_text

        folder = Path(folder)
        names = list(self.correct)
        with_dist = list(self.log_prob)
        arrays: dict[str, np.ndarray] = {"fold": self.fold, "counted": self.counted}
        if self.changed_counted is not None:
            arrays["changed_counted"] = self.changed_counted
        for i, p in enumerate(names):
            arrays[f"correct_{i}"] = self.correct[p]
            arrays[f"seconds_{i}"] = np.asarray(self.seconds[p], dtype=float)
            if p in self.changed_correct:
                arrays[f"changed_correct_{i}"] = self.changed_correct[p]
            if p in self.log_prob:
                arrays[f"log_prob_{i}"] = self.log_prob[p]
        runs = [r.item() if isinstance(r, np.generic) else r for r in self.runs.tolist()]
        meta = {"format": CV_FORMAT, "variables": list(self.variables), "runs": runs,
                "predictors": names, "with_distributions": with_dist,
                "changed": sorted(self.changed_correct, key=names.index),
                "info": {p: [jsonable(i) for i in self.info[p]] for p in names}}

        def write_npz(tmp: str) -> None:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)

        folder.mkdir(parents=True, exist_ok=True)
        atomic_write(folder / CV_ARRAYS, write_npz)
        atomic_write_text(folder / CV_META, json.dumps(meta, indent=1) + "\n")
        return folder

    @classmethod
    def load(cls, folder: str | os.PathLike) -> CVResult:
        """The :class:`CVResult` written by :meth:`save` into ``folder``."""
        folder = Path(folder)
        try:
            meta = json.loads((folder / CV_META).read_text(encoding="utf-8"))
            with np.load(folder / CV_ARRAYS, allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
        except (OSError, ValueError) as err:
            raise DataError(f"{str(folder)!r}: no readable cross-validation result ({err})") from None
        if meta.get("format") != CV_FORMAT:
            raise DataError(f"{str(folder / CV_META)!r}: not a {CV_FORMAT} file")
        names = meta["predictors"]
        pos = {p: i for i, p in enumerate(names)}
        runs = np.empty(len(meta["runs"]), dtype=object)
        runs[:] = meta["runs"]
        return cls(
            variables=tuple(meta["variables"]), runs=runs, fold=arrays["fold"],
            correct={p: arrays[f"correct_{pos[p]}"] for p in names},
            counted=arrays["counted"],
            seconds={p: arrays[f"seconds_{pos[p]}"] for p in names},
            info={p: list(meta["info"][p]) for p in names},
            changed_correct={p: arrays[f"changed_correct_{pos[p]}"] for p in meta["changed"]},
            changed_counted=arrays.get("changed_counted"),
            log_prob={p: arrays[f"log_prob_{pos[p]}"] for p in meta["with_distributions"]},
        )


CV_FORMAT = "dbnlab-cv/1"
CV_META = "cv.json"
CV_ARRAYS = "cv.npz"


def default_predictors(
    template: DBN,
    *,
    method: str = "exact",
    max_iter: int = 30,
    tol: float = DEFAULT_TOL,
    n_init: int = 1,
    n_particles: int = 500,
    hmm_states: int = 20,
    baselines: Sequence[str] = ("same_as_before", "no_hidden", "flat_hmm", "classifier", "history"),
    history_lags: int = 3,
    history_rounds: int = 30,
) -> dict[str, Callable[[], Any]]:
    """Factories of the DBN predictor and the named baselines, by predictor name
    (``history_lags``, ``history_rounds``: the steps of history and the boosting rounds of
    :class:`HistoryPredictor`)."""
    known = {"same_as_before", "no_hidden", "flat_hmm", "classifier", "history"}
    unknown = sorted(set(baselines) - known)
    if unknown:
        raise ParameterError(f"unknown baseline(s) {unknown}; choose among {sorted(known)}")
    out: dict[str, Callable[[], Any]] = {}
    if "same_as_before" in baselines:
        out["same_as_before"] = lambda: SameAsBefore(template)
    out["dbn"] = lambda: DBNPredictor(template, method=method, max_iter=max_iter, tol=tol,
                                      n_init=n_init, n_particles=n_particles)
    if "no_hidden" in baselines:
        out["no_hidden"] = lambda: NoHiddenDBN(template)
    if "flat_hmm" in baselines:
        out["flat_hmm"] = lambda: FlatHMM(template, n_states=hmm_states, max_iter=max_iter, tol=tol)
    if "classifier" in baselines:
        out["classifier"] = lambda: ClassifierPredictor(template)
    if "history" in baselines:
        out["history"] = lambda: HistoryPredictor(template, lags=history_lags, max_iter=history_rounds)
    return out


def _run_fold(
    data: pd.DataFrame,
    template: DBN,
    test_runs: np.ndarray,
    predictors: Mapping[str, Callable[[], Any]],
    seed_seq: np.random.SeedSequence,
) -> dict[str, Any]:
    test_mask = data[RUN_COLUMN].isin(list(test_runs)).to_numpy()
    train, test = data.loc[~test_mask], data.loc[test_mask]
    targets = target_variables(template)
    enc = encode(template, observed_frame(template, test))
    actual = enc.values[:, [template.index(v) for v in targets]]
    out: dict[str, Any] = {"runs": enc.runs, "correct": {}, "seconds": {}, "info": {},
                           "changed_correct": {}, "log_prob": {}}
    changed = change_steps(actual, enc.starts)
    rngs = [np.random.default_rng(s) for s in seed_seq.spawn(len(predictors))]
    for (name, factory), rng in zip(predictors.items(), rngs):
        t0 = time.perf_counter()
        predictor = factory().fit(train, rng=rng)
        dist = None
        if hasattr(predictor, "predict_distribution"):
            dist = predictor.predict_distribution(test)
            pred = _argmax(dist)
        else:
            pred = predictor.predict(test)
        predicted = np.stack([np.asarray(pred[v], dtype=np.int64) for v in targets], axis=1)
        if predicted.shape != actual.shape:
            raise DataError(
                f"predictor {name!r} returned predictions of shape {predicted.shape}, "
                f"expected {actual.shape}"
            )
        correct, counted = score_predictions(actual, predicted, enc.starts, enc.lengths)
        out["correct"][name] = correct
        out["counted"] = counted
        masked = np.where(changed, actual, MISSING)
        out["changed_correct"][name], out["changed_counted"] = score_predictions(
            masked, predicted, enc.starts, enc.lengths)
        if dist is not None:
            out["log_prob"][name] = log_probability([dist[v] for v in targets], actual,
                                                    enc.starts, enc.lengths)
        out["seconds"][name] = time.perf_counter() - t0
        model = getattr(predictor, "model_", None)
        info: dict[str, Any] = {}
        if model is not None:
            info = {"n_iter": int(getattr(model, "n_iter_", 0)),
                    "converged": getattr(model, "converged_", None)}
        out["info"][name] = info
    return out


def _run_fold_task(task: tuple[Any, ...]) -> dict[str, Any]:
    return _run_fold(*task)


def cross_validate(
    data: pd.DataFrame,
    template: DBN,
    *,
    n_folds: int = 10,
    seed: int,
    predictors: Mapping[str, Callable[[], Any]] | None = None,
    n_jobs: int = 1,
    progress: bool = False,
    **predictor_options: Any,
) -> CVResult:
    """n-fold cross-validation over runs of every predictor in the same folds.

    Parameters
    ----------
    data
        The discrete data set: a ``run`` column and one column per observed variable of
        ``template`` (state names or codes).
    template
        The DBN structure (and state names) to learn in every fold; its CPDs are not used.
    n_folds
        Number of folds (every run in exactly one test fold; :func:`make_folds`).
    seed
        Fixes the folds and every fold's random streams (``SeedSequence(seed).spawn``): the same
        seed gives the same result for any ``n_jobs``.
    predictors
        ``{name: factory}``, each factory returning an object with ``fit(train, rng=...)`` and
        ``predict(test)``. Default: :func:`default_predictors` with ``predictor_options``.
    n_jobs
        Worker processes over folds (``-1``: all cores; :func:`dbnlab.parallel.parallel_map`).
    """
    if RUN_COLUMN not in data.columns:
        raise DataError(f"cross-validation over runs needs a {RUN_COLUMN!r} column")
    data = observed_frame(template, data)
    if predictors is None:
        predictors = default_predictors(template, **predictor_options)
    elif predictor_options:
        raise ParameterError(
            f"options {sorted(predictor_options)} apply to the default predictors only"
        )
    runs = run_labels(data)
    folds = make_folds(runs, n_folds, seed=seed)
    seqs = np.random.SeedSequence(seed).spawn(n_folds)
    tasks = [(data, template, f, predictors, s) for f, s in zip(folds, seqs)]
    # new workers: a fold grows a worker by hundreds of MB, which trips joblib's leak guard in
    # workers whose first task was light (dbnlab.parallel.fresh_local_workers)
    results = parallel_map(_run_fold_task, tasks, n_jobs=n_jobs, desc="folds", progress=progress,
                           fresh_workers=True)

    position = {r: i for i, r in enumerate(runs.tolist())}
    targets = target_variables(template)
    names = list(predictors)
    correct = {p: np.zeros((len(runs), len(targets)), dtype=np.int64) for p in names}
    counted = np.zeros((len(runs), len(targets)), dtype=np.int64)
    fold = np.full(len(runs), -1, dtype=np.int64)
    seconds = {p: np.zeros(n_folds) for p in names}
    info: dict[str, list[dict[str, Any]]] = {p: [] for p in names}
    changed_correct = {p: np.zeros_like(counted) for p in names}
    changed_counted = np.zeros_like(counted)
    with_dist = sorted({p for res in results for p in res["log_prob"]}, key=names.index)
    log_prob = {p: np.zeros(counted.shape) for p in with_dist}
    for k, res in enumerate(results):
        rows = np.array([position[r] for r in res["runs"].tolist()], dtype=np.int64)
        if np.any(fold[rows] >= 0):
            raise DataError("a run was tested in two folds")  # guarded by make_folds
        fold[rows] = k
        counted[rows] = res["counted"]
        changed_counted[rows] = res["changed_counted"]
        for p in names:
            correct[p][rows] = res["correct"][p]
            changed_correct[p][rows] = res["changed_correct"][p]
            if p in log_prob:
                log_prob[p][rows] = res["log_prob"][p]
            seconds[p][k] = res["seconds"][p]
            info[p].append(res["info"][p])
    return CVResult(targets, runs, fold, correct, counted, seconds, info, changed_correct,
                    changed_counted, log_prob)


def cross_validate_stage(
    stage_dir: str | os.PathLike,
    data: pd.DataFrame,
    template: DBN,
    *,
    n_folds: int = 10,
    seed: int,
    n_jobs: int = 1,
    progress: bool = False,
    force: bool = False,
    **predictor_options: Any,
) -> tuple[CVResult, bool]:
    """:func:`cross_validate` with the default predictors, run as a reusable stage:
    ``(result, reused)``.

    The result is saved in ``stage_dir`` (:meth:`CVResult.save`) under a key made of the data,
    the template (:func:`dbnlab.experiments.reuse.model_digest`), ``n_folds``, ``seed``, the
    predictor options and the package code; an identical later call reads it back instead of
    running the folds (``force``: run them anyway). The result is always the one read back from
    the stage files, so reusing and recomputing give the same tables (wall-clock ``seconds``
    apart, which are those of the run that computed them)."""
    from dbnlab.experiments.reuse import code_inputs, frame_digest, jsonable, model_digest
    from dbnlab.stages import reuse_or_build

    frame = observed_frame(template, data)
    params = {"stage": "cross_validate", "data": frame_digest(frame),
              "template": model_digest(template), "n_folds": int(n_folds), "seed": int(seed),
              "options": jsonable(dict(predictor_options))}

    def build(folder: Path) -> None:
        cross_validate(frame, template, n_folds=n_folds, seed=seed, n_jobs=n_jobs,
                       progress=progress, **predictor_options).save(folder)

    return reuse_or_build(stage_dir, build, CVResult.load, params=params, inputs=code_inputs(),
                          force=force)


# ------------------------------------------------------------------------------------ intervals
def bootstrap_accuracy(
    correct: np.ndarray,
    counted: np.ndarray,
    *,
    rng: np.random.Generator,
    n_boot: int = 1000,
    level: float = 0.95,
    reference: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Percentile bootstrap over runs of pooled accuracies (and of a paired difference).

    ``correct``, ``counted``: int ``(R, V)``. Runs are drawn with replacement ``n_boot`` times;
    each draw gives per-variable accuracies ``(V,)`` and their mean. With ``reference`` (another
    predictor's ``correct`` on the same runs) the same draws give the difference in points.

    Returns ``{"point": (V + 1,), "low": (V + 1,), "high": (V + 1,)}`` in percent, the last entry
    the mean over variables; and ``"diff_point"``, ``"diff_low"``, ``"diff_high"`` with
    ``reference``. A variable without a scored step has no accuracy (NaN) and is left out of the
    mean; a draw without one of its steps is left out of its interval.
    """
    correct = np.asarray(correct, dtype=float)
    counted = np.asarray(counted, dtype=float)
    if correct.shape != counted.shape or correct.ndim != 2:
        raise ParameterError(f"correct {correct.shape} and counted {counted.shape} must be (R, V)")
    if not 0 < level < 1:
        raise ParameterError(f"level must be in (0, 1), got {level}")
    n_runs = correct.shape[0]

    def pct(c: np.ndarray, n: np.ndarray) -> np.ndarray:
        acc = pooled_pct(c, n)
        return np.concatenate([acc, mean_over_variables(acc)[..., None]], axis=-1)

    idx = rng.integers(0, n_runs, size=(n_boot, n_runs))  # (B, R)
    n_b = counted[idx].sum(axis=1)  # (B, V)
    acc_b = pct(correct[idx].sum(axis=1), n_b)
    alpha = (1.0 - level) / 2.0
    out = {
        "point": pct(correct.sum(axis=0), counted.sum(axis=0)),
        "low": _quantile(acc_b, alpha),
        "high": _quantile(acc_b, 1.0 - alpha),
    }
    if reference is not None:
        reference = np.asarray(reference, dtype=float)
        ref_b = pct(reference[idx].sum(axis=1), n_b)
        diff_b = acc_b - ref_b
        out["diff_point"] = out["point"] - pct(reference.sum(axis=0), counted.sum(axis=0))
        out["diff_low"] = _quantile(diff_b, alpha)
        out["diff_high"] = _quantile(diff_b, 1.0 - alpha)
    return out


def _quantile(draws: np.ndarray, q: float) -> np.ndarray:
    """Per column, the ``q`` quantile of the draws in which the column has an accuracy (a draw
    of runs without a scored step of a variable has none); NaN if no draw has one."""
    if not np.isnan(draws).any():
        return np.quantile(draws, q, axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: NaN, as documented
        return np.nanquantile(draws, q, axis=0)
