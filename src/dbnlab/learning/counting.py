"""Counting maximum likelihood (with Dirichlet pseudo-counts) for fully observed models.

The no-hidden baseline: every CPD entry's count is the number of rows (times t >= 1 for the
transition slice, t = 0 for the initial slice) where the variable and its parents took those
values. Same M-step, learned attributes and confidence counts as EM
(:mod:`dbnlab.learning.em`). Missing values follow :mod:`dbnlab.inference.exact`: barren ones
are skipped; those present values depend on make the counts expectations under the model's
current CPDs (one EM step — use ``fit(method="exact")`` to iterate).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from dbnlab.errors import ModelError
from dbnlab.inference import exact
from dbnlab.learning.em import backoff_weights, check_params, check_prior, maximise
from dbnlab.learning.pooled import confidence_counts

if TYPE_CHECKING:
    from dbnlab.model.dbn import DBN


def fit_counts(model: DBN, data: Any, *, pseudo_count: float = 1.0, prior: str = "uniform") -> DBN:
    """Set ``model``'s CPDs to the (pseudo-count smoothed) frequencies in ``data``; returns it.
    ``prior``: as in :func:`dbnlab.learning.em.fit_em`."""
    check_params(1, 0.0, 1, "model", pseudo_count)
    check_prior(prior)
    if model.hidden:
        raise ModelError(
            f"counting MLE needs a fully observed model; {list(model.hidden)} are hidden "
            "(use fit(method='exact'))"
        )
    lay = exact.layout(model, data)
    counts = exact.expected_counts(lay, model)
    weights = backoff_weights(model, lay.enc, pseudo_count) if prior == "backoff" else None
    trans, init = maximise(model, counts, pseudo_count, weights)
    model.transition.update(trans)
    model.initial.update(init)
    after = exact.expected_counts(lay, model)
    model.log_likelihood_history_ = [after.log_likelihood]
    model.n_iter_ = 1
    model.converged_ = True
    model.confidence_counts_ = confidence_counts(model, counts.transition)
    model.initial_confidence_counts_ = {n: a.copy() for n, a in counts.initial.items()}
    return model
