"""Pooled CPDs: a full table from a log-linear model of the parents.

A free CPD row per parent configuration needs data in every configuration. A rare child value
-- a failure in 1 % of the steps -- spread over 10^4 configurations is left to the prior almost
everywhere, and the few rows that saw it overstate it. A *pooled* CPD instead models the
child's log-odds as a sum of one term per parent value: a multinomial logistic regression on
the one-hot parents (L2 penalty ``1 / C``, scikit-learn's convention), fitted separately for
each value of the child's own previous value when that is a parent (a status that changes from
``begin`` follows other laws than one that changes from ``normal``). The table is that model
evaluated on every parent configuration, so inference, sampling and the model file stay
tabular.

The M-step fits it to the (expected) counts of the family, each cell weighted by its count;
the group's Dirichlet prior enters as a floor: ``p = (N p_logistic + a u) / (N + a)``, with ``N``
the group's total count, ``a`` its total pseudo-count and ``u`` the prior's distribution (so a
child value the group never saw keeps a small probability). Structural zeros stay zero. For a
family without hidden variables the counts are the same at every EM iteration and so is the
fit (cached), and EM still never lowers the objective; the Dirichlet log-prior
(:func:`dbnlab.learning.em.log_prior`) leaves pooled CPDs out.

A model names its pooled CPDs in ``model.metadata["pooled_cpds"]`` (the structure variant
sets it: :mod:`dbnlab.features.structure`), and may give a pooled CPD pairwise interactions of
its parents in ``model.metadata["pooled_interactions"]`` (:data:`INTERACTIONS_KEY`): one more
term per joint value of the pair. The navigation models use none (docs/findings.md, *Where it
falls short*, has the measurement). Their confidence counts (§4.3) are not the counts
of the configuration, mostly zero, but what the row's estimate rests on: the smallest count,
in the same group, of the values its parents take (:func:`confidence_counts`).
"""

from __future__ import annotations

import hashlib
import weakref
from collections import OrderedDict
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from dbnlab.errors import ModelError

if TYPE_CHECKING:
    from dbnlab.model.dbn import DBN

POOLED_KEY = "pooled_cpds"
"""The metadata key listing a model's pooled CPDs."""

INTERACTIONS_KEY = "pooled_interactions"
"""The metadata key of the pairwise interactions of a pooled CPD's parents: ``{child: [[[name,
lag], [name, lag]], ...]}``. Each pair adds one term per joint value of the two parents to the
log-odds (:func:`fit_pooled`)."""

DEFAULT_C = 1.0
"""Inverse L2 penalty of the logistic fit (scikit-learn's ``C``). On the paper-profile data,
10-fold held-out log-likelihoods of the ``mission_status`` transitions out of ``begin`` and
``normal``: -667 nats at C = 0.3, -625 at 1, -615 at 3; a counting table over the same parents:
-919 and worse."""

_CACHE: OrderedDict[str, np.ndarray] = OrderedDict()
_CACHE_SIZE = 32


def pooled_names(model: DBN) -> tuple[str, ...]:
    """The names in ``model.metadata["pooled_cpds"]`` (``ModelError`` if one is not a variable
    with a transition CPD)."""
    names = tuple(model.metadata.get(POOLED_KEY, ()) or ())
    for n in names:
        if n not in model.transition or n in model.roots:
            raise ModelError(f"metadata {POOLED_KEY!r} names {n!r}, which is not a variable with a transition CPD")
    return names


def interaction_axes(model: DBN, name: str) -> tuple[tuple[int, int], ...]:
    """The parent axes of ``name``'s CPD that interact (``model.metadata[INTERACTIONS_KEY]``):
    pairs of distinct parents, neither the child's own previous value (``ModelError`` else)."""
    spec = model.metadata.get(INTERACTIONS_KEY) or {}
    if not isinstance(spec, Mapping) or not isinstance(spec.get(name, []), (list, tuple)):
        raise ModelError(f"metadata {INTERACTIONS_KEY!r} must map a variable to a list of parent pairs, "
                         f"got {spec!r}")
    pairs = spec.get(name, ())
    refs = [tuple(r) for r in model.parents[name]]
    own = _self_axis(model, name)
    out = []
    for pair in pairs:
        try:
            a, b = (refs.index((str(r[0]), int(r[1]))) for r in pair)
        except (ValueError, TypeError, IndexError):
            raise ModelError(f"metadata {INTERACTIONS_KEY!r} of {name!r}: {pair!r} is not a pair of its "
                             f"parents {refs}") from None
        if a == b or own in (a, b):
            raise ModelError(f"metadata {INTERACTIONS_KEY!r} of {name!r}: {pair!r} must name two "
                             f"distinct parents other than its own previous value")
        out.append((a, b))
    return tuple(out)


def _self_axis(model: DBN, name: str) -> int | None:
    refs = list(model.parents[name])
    return refs.index((name, 1)) if (name, 1) in refs else None


def _groups(model: DBN, name: str, shape: tuple[int, ...]) -> tuple[int | None, list[Any]]:
    axis = _self_axis(model, name)
    if axis is None:
        return None, [()]
    return axis, [tuple([slice(None)] * axis + [g]) for g in range(shape[axis])]


def fit_pooled(model: DBN, name: str, counts: np.ndarray, prior: Any, *, C: float = DEFAULT_C) -> np.ndarray:
    """The pooled transition CPD of ``name`` (shape of ``model.transition[name]``) fitted to
    ``counts`` (the same shape) with the Dirichlet pseudo-counts ``prior`` (a scalar or an
    array broadcastable to the CPD) as floor (module docstring)."""
    cur = np.asarray(model.transition[name])
    counts = np.asarray(counts, dtype=float)
    if counts.shape != cur.shape:
        raise ModelError(f"counts of {name!r} have shape {counts.shape}, its CPD {cur.shape}")
    prior_arr = np.asarray(prior, dtype=float)
    mask = cur > 0
    digest = hashlib.sha256(_counts_digest(counts))
    for a in (np.packbits(mask), prior_arr):
        digest.update(np.ascontiguousarray(a).tobytes())
    pairs = interaction_axes(model, name)
    own = _self_axis(model, name)
    digest.update(repr((name, cur.shape, prior_arr.shape, float(C), pairs)).encode())
    key = digest.hexdigest()
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key].copy()
    alpha = np.broadcast_to(prior_arr, cur.shape) * mask
    out = np.empty_like(cur, dtype=float)
    _, groups = _groups(model, name, cur.shape)
    # within a group the child's own previous value is gone: later parent axes shift down by one
    local = tuple(tuple(j - (own is not None and j > own) for j in pair) for pair in pairs)
    for g in groups:
        out[g] = _fit_group(counts[g], alpha[g], cur[g] > 0, C=C, pairs=local)
    _CACHE[key] = out
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return out.copy()


_DIGESTS: dict[int, tuple[weakref.ref, bytes]] = {}


def _read_only(a: np.ndarray) -> bool:
    """Whether nothing can write ``a``'s entries: it and every array it views are read-only."""
    while isinstance(a, np.ndarray):
        if a.flags.writeable:
            return False
        a = a.base
    return True


def _counts_digest(counts: np.ndarray) -> bytes:
    """sha256 of ``counts``' nonzero entries (positions and values): a pooled table has ~10^6
    rows, of which the data visit a few thousand. Remembered for a read-only array, which is
    what the exact E-step hands at every EM iteration for a family without hidden variables
    (:func:`dbnlab.inference.exact.expected_counts`), so that scanning its ~10^7 entries
    happens once per fit, not once per iteration."""
    frozen = _read_only(counts)
    if frozen:
        hit = _DIGESTS.get(id(counts))
        if hit is not None and hit[0]() is counts:
            return hit[1]
    nz = np.flatnonzero(counts)
    digest = hashlib.sha256(nz.tobytes())
    digest.update(np.ascontiguousarray(counts.ravel()[nz]).tobytes())
    out = digest.digest()
    if frozen:
        key = id(counts)

        def forget(ref: weakref.ref, key: int = key) -> None:
            if _DIGESTS.get(key, (None,))[0] is ref:
                del _DIGESTS[key]

        _DIGESTS[key] = (weakref.ref(counts, forget), out)
    return out


def _fit_group(counts: np.ndarray, alpha: np.ndarray, allowed: np.ndarray, *, C: float,
               pairs: tuple[tuple[int, int], ...] = ()) -> np.ndarray:
    """One group's rows: ``counts``, ``alpha``, ``allowed`` of shape ``(*cards, K)``; ``pairs``:
    the axes of ``cards`` whose joint values get a term of their own."""
    from sklearn.linear_model import LogisticRegression

    cards = counts.shape[:-1]
    k = counts.shape[-1]
    n = float(counts.sum())
    a_row = alpha.reshape(-1, k).mean(axis=0)
    a_tot = float(a_row.sum())
    u = a_row / a_tot if a_tot > 0 else np.full(k, 1.0 / k)
    p = np.broadcast_to(u, counts.shape).copy()
    if n > 0:
        flat = counts.reshape(-1, k)
        cells, classes = np.nonzero(flat > 0)
        observed = np.unique(classes)
        if len(observed) == 1 or not cards:
            p_lr = np.broadcast_to(flat.sum(axis=0) / n, counts.shape)
        else:
            configs = np.stack(np.unravel_index(cells, cards), axis=1)
            offsets = np.concatenate([[0], np.cumsum(cards)[:-1]]).astype(int)
            pair_cards = [cards[a] * cards[b] for a, b in pairs]
            pair_offsets = int(sum(cards)) + np.concatenate([[0], np.cumsum(pair_cards)[:-1]]).astype(int)
            z = np.zeros((len(cells), int(sum(cards)) + int(sum(pair_cards))))
            rows = np.arange(len(cells))
            for j, off in enumerate(offsets):
                z[rows, off + configs[:, j]] = 1.0
            for (a, b), off in zip(pairs, pair_offsets):
                z[rows, off + configs[:, a] * cards[b] + configs[:, b]] = 1.0
            lr = LogisticRegression(C=C, max_iter=2000, tol=1e-8)
            lr.fit(z, classes, sample_weight=flat[cells, classes])
            coef, icpt = lr.coef_, lr.intercept_
            if len(lr.classes_) == 2:  # sklearn's binary form: one logit for the second class
                coef = np.vstack([np.zeros_like(coef[0]), coef[0]])
                icpt = np.array([0.0, icpt[0]])
            logit = np.broadcast_to(icpt, (*cards, len(lr.classes_))).copy()
            for j, (off, card) in enumerate(zip(offsets, cards)):
                shape = [1] * len(cards) + [len(lr.classes_)]
                shape[j] = card
                logit += coef[:, off:off + card].T.reshape(shape)
            for (a, b), off, pc in zip(pairs, pair_offsets, pair_cards):
                shape = [1] * len(cards) + [len(lr.classes_)]
                shape[a], shape[b] = cards[a], cards[b]
                term = coef[:, off:off + pc].T.reshape(cards[a], cards[b], -1)
                logit += (term if a < b else term.transpose(1, 0, 2)).reshape(shape)
            logit -= logit.max(axis=-1, keepdims=True)
            e = np.exp(logit)
            p_lr = np.zeros(counts.shape)
            p_lr[..., lr.classes_] = e / e.sum(axis=-1, keepdims=True)
        p = (n * p_lr + a_tot * u) / (n + a_tot)
    p = np.where(allowed, p, 0.0)
    z = p.sum(axis=-1, keepdims=True)
    return np.where(z > 0, p / np.where(z > 0, z, 1.0), np.where(allowed, 1.0, 0.0) / np.maximum(allowed.sum(-1, keepdims=True), 1))


def maximise_pooled(model: DBN, counts: Mapping[str, np.ndarray], new: dict[str, np.ndarray],
                    prior: Mapping[str, Any] | None, pseudo_count: float) -> None:
    """Replace, in ``new`` (an M-step's transition CPDs), the pooled CPDs of ``model`` by their
    fit to ``counts``; ``prior``: per-variable pseudo-counts (else ``pseudo_count``)."""
    for n in pooled_names(model):
        if n in counts:
            new[n] = fit_pooled(model, n, counts[n], (prior or {}).get(n, pseudo_count))


def confidence_counts(model: DBN, counts: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A copy of the transition ``counts`` with each pooled CPD's entries replaced by what its
    rows rest on: per row, the smallest count (in the row's group) of a value one of its parents
    takes, or of the joint value of two interacting parents (:func:`interaction_axes`), spread
    evenly over the child axis (so a row's sum is that count)."""
    out = {n: np.array(a, dtype=float, copy=True) for n, a in counts.items()}
    for n in pooled_names(model):
        if n not in out:
            continue
        c = out[n]
        axis = _self_axis(model, n)
        rows = c.sum(axis=-1)
        others = [j for j in range(rows.ndim) if j != axis]
        support = rows
        if others:
            support = np.full(rows.shape, np.inf)
            for j in others:
                keep = tuple(i for i in others if i != j)
                support = np.minimum(support, rows.sum(axis=keep, keepdims=True))
            for pair in interaction_axes(model, n):
                keep = tuple(i for i in others if i not in pair)
                support = np.minimum(support, rows.sum(axis=keep, keepdims=True))
        out[n] = np.repeat((support / c.shape[-1])[..., None], c.shape[-1], axis=-1)
    return out
