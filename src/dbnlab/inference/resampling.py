"""Resampling schemes and log-weight helpers for particle filters.

Every scheme has the signature ``ancestors = scheme(weights, M, *, rng)``: ``weights`` are
normalised weights, shape ``(N,)`` or ``(R, N)`` (one row per independent filter, e.g. one per
run), ``M`` the number of offspring to draw per row, and the result the int64 indices of the
ancestors, shape ``(M,)`` or ``(R, M)``, sorted within each row. The expected number of copies of
particle ``i`` is ``M * weights[i]`` for every scheme (they are unbiased); they differ in variance:
multinomial > residual > stratified >= systematic (the last is not always lower but usually is).

All schemes reduce to one inverse-CDF lookup of sorted uniforms in the cumulative weights; the
lookup is done for all rows at once with :func:`numpy.searchsorted` on the row-offset cumulative
sums (row ``r`` lives in ``[r, r + 1]``), so there is no Python loop at all.

Log-weight helpers: :func:`log_sum_exp`, :func:`normalise_log_weights` (max subtracted before
``exp``), :func:`ess` and :func:`ess_from_log_weights`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dbnlab.errors import ParameterError

__all__ = [
    "SCHEMES",
    "ess",
    "ess_from_log_weights",
    "get_scheme",
    "inverse_cdf",
    "log_sum_exp",
    "multinomial",
    "normalise_log_weights",
    "residual",
    "stratified",
    "systematic",
]


# ---------------------------------------------------------------------------- log-weight helpers
def log_sum_exp(log_w: np.ndarray, axis: int = -1) -> np.ndarray:
    """``log(sum(exp(log_w)))`` along ``axis``, stable; ``-inf`` where every entry is ``-inf``."""
    log_w = np.asarray(log_w, dtype=float)
    m = np.max(log_w, axis=axis, keepdims=True)
    safe = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(log_w - safe), axis=axis, keepdims=True)) + safe
    return np.squeeze(out, axis=axis)


def normalise_log_weights(log_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised weights and the log of their sum, along the last axis.

    Parameters
    ----------
    log_w
        ``(..., N)`` log-weights (``-inf`` allowed).

    Returns
    -------
    weights
        ``(..., N)`` non-negative, summing to one along the last axis. A row whose entries are all
        ``-inf`` (every particle impossible) gets uniform weights.
    log_total
        ``(...)`` ``log(sum(exp(log_w)))`` (``-inf`` for such rows).
    """
    log_w = np.asarray(log_w, dtype=float)
    m = np.max(log_w, axis=-1, keepdims=True)
    finite = np.isfinite(m)
    e = np.exp(log_w - np.where(finite, m, 0.0))  # one exp pass
    total = e.sum(axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = e / total
        log_total = np.squeeze(np.log(total) + m, axis=-1)
    if not np.all(finite):
        w = np.where(finite, w, 1.0 / log_w.shape[-1])
        log_total = np.where(np.squeeze(finite, axis=-1), log_total, -np.inf)
    return w, log_total


def ess(weights: np.ndarray) -> np.ndarray:
    """Effective sample size ``1 / sum(w**2)`` of normalised weights, along the last axis."""
    w = np.asarray(weights, dtype=float)
    return 1.0 / np.sum(w * w, axis=-1)


def ess_from_log_weights(log_w: np.ndarray) -> np.ndarray:
    """Effective sample size ``(sum w)^2 / sum w^2`` from unnormalised log-weights (last axis)."""
    w, _ = normalise_log_weights(log_w)
    return ess(w)


# ---------------------------------------------------------------------------- the kernel
def inverse_cdf(uniforms: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Ancestors of sorted ``uniforms`` in ``[0, 1)`` under normalised ``weights``.

    ``uniforms``: ``(M,)`` or ``(R, M)``; ``weights``: ``(N,)`` or ``(R, N)``. Returns int64 indices
    ``a`` with ``cumsum(w)[a - 1] <= u < cumsum(w)[a]`` (zero-weight particles are never chosen).
    """
    w = np.asarray(weights, dtype=float)
    u = np.asarray(uniforms, dtype=float)
    flat = w.ndim == 1
    if flat:
        w = w[None, :]
        u = u[None, :]
    r, n = w.shape
    cs = np.cumsum(w, axis=1)
    total = cs[:, -1:]
    if np.any(~np.isfinite(total)) or np.any(total <= 0):
        raise ParameterError("resampling weights must be finite, non-negative and not all zero")
    cs = cs / total
    cs[:, -1] = 1.0
    offset = np.arange(r, dtype=float)[:, None]
    idx = np.searchsorted((cs + offset).ravel(), (u + offset).ravel(), side="right")
    idx = idx.reshape(u.shape) - (np.arange(r) * n)[:, None]
    np.clip(idx, 0, n - 1, out=idx)
    idx = idx.astype(np.int64)
    return idx[0] if flat else idx


def _rows(weights: np.ndarray) -> tuple[np.ndarray, bool]:
    w = np.asarray(weights, dtype=float)
    if w.ndim not in (1, 2) or w.shape[-1] == 0:
        raise ParameterError(f"weights must have shape (N,) or (R, N) with N > 0, got {w.shape}")
    if np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ParameterError("resampling weights must be finite and non-negative")
    return (w[None, :], True) if w.ndim == 1 else (w, False)


def _check_m(m: int) -> int:
    if int(m) != m or m < 1:
        raise ParameterError(f"the number of offspring M must be a positive integer, got {m!r}")
    return int(m)


# ---------------------------------------------------------------------------- schemes
def multinomial(weights: np.ndarray, m: int, *, rng: np.random.Generator) -> np.ndarray:
    """``m`` independent draws from the weights (sorted uniforms by normalised exponential
    spacings)."""
    w, flat = _rows(weights)
    m = _check_m(m)
    spacings = rng.exponential(size=(w.shape[0], m + 1))
    u = np.cumsum(spacings, axis=1)
    u = u[:, :-1] / u[:, -1:]
    a = inverse_cdf(u, w)
    return a[0] if flat else a


def stratified(weights: np.ndarray, m: int, *, rng: np.random.Generator) -> np.ndarray:
    """One uniform in each stratum ``[k/m, (k+1)/m)``."""
    w, flat = _rows(weights)
    m = _check_m(m)
    u = (np.arange(m)[None, :] + rng.random(size=(w.shape[0], m))) / m
    a = inverse_cdf(u, w)
    return a[0] if flat else a


def systematic(weights: np.ndarray, m: int, *, rng: np.random.Generator) -> np.ndarray:
    """One uniform shared by all strata: ``u_k = (k + U) / m`` (computed as offspring counts)."""
    w, flat = _rows(weights)
    m = _check_m(m)
    r, n = w.shape
    shift = rng.random(size=(r, 1))
    # offspring counts without a search: #{k : (k + U) / m < c} = clip(ceil(c m - U), 0, m)
    cs = np.cumsum(w, axis=1)
    total = cs[:, -1:]
    if np.any(total <= 0):
        raise ParameterError("resampling weights must be finite, non-negative and not all zero")
    cs = cs / total
    cs[:, -1] = 1.0
    f = np.clip(np.ceil(cs * m - shift), 0, m).astype(np.int64)
    counts = np.diff(f, axis=1, prepend=0)
    a = np.repeat(np.tile(np.arange(n), r), counts.ravel()).reshape(r, m)
    return a[0] if flat else a


def residual(weights: np.ndarray, m: int, *, rng: np.random.Generator) -> np.ndarray:
    """``floor(m w_i)`` deterministic copies of particle ``i``, the rest drawn multinomially from
    the residual weights."""
    w, flat = _rows(weights)
    m = _check_m(m)
    r, n = w.shape
    w = w / w.sum(axis=1, keepdims=True)
    mw = m * w
    copies = np.floor(mw).astype(np.int64)
    n_det = copies.sum(axis=1)
    n_rest = m - n_det  # (R,) between 0 and n - 1
    out = np.empty((r, m), dtype=np.int64)
    # deterministic part: particle i repeated copies[i] times, for every row at once
    det_rows = np.repeat(np.arange(r), n_det)
    det_idx = np.repeat(np.tile(np.arange(n), r), copies.ravel())
    det_pos = np.arange(det_rows.size) - np.repeat(np.cumsum(n_det) - n_det, n_det)
    out[det_rows, det_pos] = det_idx
    k = int(n_rest.max()) if r else 0
    if k > 0:
        res = mw - copies
        res_sum = res.sum(axis=1, keepdims=True)
        res = np.where(res_sum > 0, res / np.where(res_sum > 0, res_sum, 1.0), 1.0 / n)
        # Row r needs n_rest[r] sorted uniforms: its first n_rest[r] + 1 exponential spacings,
        # normalised by their own sum (the first n_rest[r] of k sorted uniforms would be the
        # smallest ones, biased towards the first particles, when rows need different numbers).
        spacings = rng.exponential(size=(r, k + 1))
        u = np.cumsum(spacings, axis=1)
        keep = np.arange(k)[None, :] < n_rest[:, None]
        u = np.where(keep, u[:, :-1] / u[np.arange(r), n_rest][:, None], 0.0)
        extra = inverse_cdf(u, res)  # (R, k); row r uses its first n_rest[r] draws
        rows = np.nonzero(keep)[0]
        pos = (n_det[:, None] + np.arange(k)[None, :])[keep]
        out[rows, pos] = extra[keep]
    out.sort(axis=1)
    return out[0] if flat else out


Scheme = Callable[..., np.ndarray]

SCHEMES: dict[str, Scheme] = {
    "multinomial": multinomial,
    "stratified": stratified,
    "systematic": systematic,
    "residual": residual,
}


def get_scheme(name: str | Scheme) -> Scheme:
    """A scheme by name (``multinomial``, ``stratified``, ``systematic``, ``residual``) or a
    callable with the same signature, returned as is."""
    if callable(name):
        return name
    try:
        return SCHEMES[name]
    except KeyError:
        raise ParameterError(
            f"resampling must be one of {sorted(SCHEMES)}, got {name!r}"
        ) from None
