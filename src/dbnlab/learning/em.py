"""Exact EM for DBNs with hidden variables (accumulate, then maximise).

E-step: :func:`dbnlab.inference.exact.expected_counts` — forward/backward over the joint hidden
state of every run at once, expected counts of every CPD entry from the smoothed and pairwise
posteriors (hidden parents at t and t-1 included), parameters tied over time.

M-step: :func:`maximise` — ``cpd = normalise(counts + pseudo_count)`` over the child axis, where
the Dirichlet pseudo-count is added only to entries that are non-zero in the current model, so
structural zeros stay zero (as in hmmlearn). A parent configuration with neither counts nor
pseudo-counts keeps its current row. Pooled CPDs (``model.metadata["pooled_cpds"]``) are fitted
as log-linear models of their parents instead (:mod:`dbnlab.learning.pooled`).

With ``pseudo_count > 0`` EM maximises the log-posterior (log-likelihood plus the Dirichlet
log-prior); the monitor watches that objective, and warns when it falls.
``log_likelihood_history_`` records the exact log-likelihood at every E-step.

The learned attributes (sklearn manners): ``log_likelihood_history_``, ``n_iter_`` (M-steps
done), ``converged_``, ``confidence_counts_`` / ``initial_confidence_counts_`` (expected number
of times each CPD entry was used, under the final model: §4.3 of the paper).
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

from dbnlab.checks import require_int, require_real
from dbnlab.errors import ParameterError
from dbnlab.inference import exact
from dbnlab.learning.pooled import confidence_counts, maximise_pooled, pooled_names

if TYPE_CHECKING:
    from dbnlab.model.dbn import DBN


class ConvergenceWarning(UserWarning):
    """EM's objective fell between two iterations (numerical trouble or a bug)."""


def check_params(max_iter: Any, tol: Any, n_init: Any, init: Any, pseudo_count: Any) -> None:
    require_int(max_iter, "max_iter", minimum=1)
    require_real(tol, "tol", minimum=0)
    require_int(n_init, "n_init", minimum=1)
    if init not in ("random", "model"):
        raise ParameterError(f"init must be 'random' or 'model', got {init!r}")
    require_real(pseudo_count, "pseudo_count", minimum=0)


PRIORS: tuple[str, ...] = ("uniform", "backoff")
"""Dirichlet priors of the M-step: ``"uniform"``: ``pseudo_count`` on every entry;
``"backoff"``: the same total pseudo-count per row, spread as the variable's own persistence
(see :func:`backoff_weights`)."""


def backoff_weights(model: DBN, data: Any, pseudo_count: float) -> dict[str, np.ndarray]:
    """Pseudo-counts of the ``"backoff"`` prior from ``data`` (a frame, or its
    :class:`~dbnlab.model.data.Encoded` form), ``{variable: array broadcastable to its
    transition CPD}``, fixed from the data before EM starts (so EM still maximises one
    log-posterior and never lowers it).

    For an observed variable with its own previous value among its parents, every row of its
    transition CPD gets ``pseudo_count * K * P(x[t] | x[t-1])`` (the frequencies of the data,
    add-one smoothed) instead of ``pseudo_count`` on each of its ``K`` entries; an observed
    variable without that parent gets ``pseudo_count * K * P(x)``. Hidden variables keep the
    uniform ``pseudo_count``. A row that the data never reached then predicts what the variable
    does on average from the same previous value, instead of a uniform guess; rows with data
    are pulled towards it by the same total weight as the uniform prior.
    """
    from dbnlab.model.data import encode, previous_codes

    enc = encode(model, data)
    out: dict[str, np.ndarray] = {}
    hidden = set(model.hidden)
    for n in model.names:
        if n in hidden or n not in model.transition:
            continue
        k = model.cardinality(n)
        col = enc.values[:, model.names.index(n)]
        prev = previous_codes(col, enc.starts)
        refs = list(model.parents[n])
        shape = [1] * len(refs) + [k]
        if (n, 1) in refs:
            ok = (col >= 0) & (prev >= 0)
            cnt = np.ones((k, k))
            np.add.at(cnt, (prev[ok], col[ok]), 1.0)
            base = cnt / cnt.sum(axis=1, keepdims=True)
            shape[refs.index((n, 1))] = k
        else:
            cnt = np.ones(k) + np.bincount(col[col >= 0], minlength=k)
            base = cnt / cnt.sum()
        out[n] = float(pseudo_count) * k * base.reshape(shape)
    return out


def check_prior(prior: Any) -> None:
    if prior not in PRIORS:
        raise ParameterError(f"prior must be one of {list(PRIORS)}, got {prior!r}")


def maximise(
    model: DBN, counts: exact.Counts, pseudo_count: float,
    weights: dict[str, np.ndarray] | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """M-step: new transition and initial CPDs from expected counts (see module docstring).
    ``weights``: per-variable transition pseudo-counts (:func:`backoff_weights`) in place of
    the scalar ``pseudo_count``."""
    out = []
    pooled = set(pooled_names(model))
    for table, cnt, w in ((model.transition, counts.transition, weights or {}),
                          (model.initial, counts.initial, {})):
        new = {}
        for n, c in cnt.items():
            if table is model.transition and n in pooled:
                continue  # fitted below
            cur = table[n]
            num = c + w.get(n, pseudo_count) * (cur > 0)
            tot = num.sum(axis=-1, keepdims=True)
            with np.errstate(invalid="ignore", divide="ignore"):
                new[n] = np.where(tot > 0, num / np.where(tot > 0, tot, 1.0), cur)
        out.append(new)
    maximise_pooled(model, counts.transition, out[0], weights, pseudo_count)
    return out[0], out[1]


def log_prior(model: DBN, pseudo_count: float, weights: dict[str, np.ndarray] | None = None) -> float:
    """Dirichlet log-prior (up to a constant) of the model's CPDs, structural zeros and pooled
    CPDs (:mod:`dbnlab.learning.pooled`) excluded."""
    if pseudo_count == 0:
        return 0.0
    total = 0.0
    pooled = set(pooled_names(model))
    for table, w in ((model.transition, weights or {}), (model.initial, {})):
        for n, cpd in table.items():
            if table is model.transition and n in pooled:
                continue
            pos = cpd > 0
            alpha = np.broadcast_to(np.asarray(w.get(n, pseudo_count), dtype=float), cpd.shape)
            total += float((alpha[pos] * np.log(cpd[pos])).sum())
    return total


def _run_em(
    model: DBN, lay: exact.Layout, *, max_iter: int, tol: float, pseudo_count: float,
    progress: bool, label: str, weights: dict[str, np.ndarray] | None = None,
) -> tuple[list[float], int, bool, exact.Counts]:
    """EM in place on ``model``: (history, n_iter, converged, counts of the final model)."""
    from tqdm.auto import tqdm

    history: list[float] = []
    objective: list[float] = []
    converged = False
    n_iter = 0
    bar = tqdm(total=max_iter, desc=label, disable=not progress, leave=False)
    counts = exact.expected_counts(lay, model)
    while True:
        history.append(counts.log_likelihood)
        objective.append(counts.log_likelihood + log_prior(model, pseudo_count, weights))
        if len(objective) >= 2:
            gain = objective[-1] - objective[-2]
            if gain < -1e-8 * max(1.0, abs(objective[-1])):
                warnings.warn(
                    f"EM objective fell by {-gain:.3g} at iteration {n_iter} "
                    f"({objective[-2]:.6f} -> {objective[-1]:.6f})",
                    ConvergenceWarning,
                    stacklevel=3,
                )
            if abs(gain) < tol:
                converged = True
                break
        if n_iter >= max_iter:
            break
        trans, init = maximise(model, counts, pseudo_count, weights)
        model.transition.update(trans)
        model.initial.update(init)
        n_iter += 1
        bar.update(1)
        bar.set_postfix(ll=f"{history[-1]:.2f}")
        counts = exact.expected_counts(lay, model)
    bar.close()
    return history, n_iter, converged, counts


def fit_em(
    model: DBN,
    data: Any,
    *,
    max_iter: int = 100,
    tol: float = 1e-4,
    n_init: int = 1,
    init: str = "random",
    pseudo_count: float = 1.0,
    prior: str = "uniform",
    rng: np.random.Generator | None = None,
    progress: bool = False,
) -> DBN:
    """Exact EM on ``model`` in place; returns it with the learned attributes set.

    Parameters
    ----------
    data
        DataFrame (see :mod:`dbnlab.model.data`); every run needs at least 2 rows.
    max_iter, tol
        At most ``max_iter`` M-steps; converged when the objective gains less than ``tol``
        (absolute, in nats) between two E-steps.
    n_init, init, rng
        ``n_init`` restarts; the best final log-likelihood wins. ``init="random"`` draws every
        restart's CPDs from ``rng`` (Dirichlet(1) rows); ``init="model"`` starts the first from
        the current CPDs and the others from random draws. ``rng`` is required whenever a draw
        is needed (restarts use ``rng.spawn``).
    pseudo_count
        Dirichlet pseudo-count added to every non-structural-zero entry at each M-step.
    prior
        ``"uniform"`` (``pseudo_count`` on every entry) or ``"backoff"`` (the same weight per
        row spread as each observed variable's own persistence: :func:`backoff_weights`).
    """
    check_params(max_iter, tol, n_init, init, pseudo_count)
    check_prior(prior)
    if not model.hidden:
        from dbnlab.learning.counting import fit_counts

        return fit_counts(model, data, pseudo_count=pseudo_count, prior=prior)
    needs_rng = init == "random" or n_init > 1
    if needs_rng and not isinstance(rng, np.random.Generator):
        raise ParameterError(
            "rng must be a numpy Generator for random initialisation or restarts "
            f"(init={init!r}, n_init={n_init}); got {rng!r}"
        )
    lay = exact.layout(model, data, min_length=2)
    weights = backoff_weights(model, lay.enc, pseudo_count) if prior == "backoff" else None
    children = rng.spawn(n_init) if needs_rng else [None] * n_init
    best: tuple[float, DBN, list[float], int, bool, exact.Counts] | None = None
    for i, child in enumerate(children):
        start = model.copy()
        if not (init == "model" and i == 0):
            start.randomize(rng=child)
        hist, n_iter, conv, counts = _run_em(
            start, lay, max_iter=max_iter, tol=tol, pseudo_count=pseudo_count,
            progress=progress, label=f"EM restart {i + 1}/{n_init}", weights=weights,
        )
        if best is None or hist[-1] > best[0]:
            best = (hist[-1], start, hist, n_iter, conv, counts)
    assert best is not None
    _, fitted, hist, n_iter, conv, counts = best
    model.transition.update({n: a.copy() for n, a in fitted.transition.items()})
    model.initial.update({n: a.copy() for n, a in fitted.initial.items()})
    model.log_likelihood_history_ = list(hist)
    model.n_iter_ = int(n_iter)
    model.converged_ = bool(conv)
    model.confidence_counts_ = confidence_counts(model, counts.transition)
    model.initial_confidence_counts_ = {n: a.copy() for n, a in counts.initial.items()}
    return model
