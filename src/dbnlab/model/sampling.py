"""Ancestral sampling of runs from a DBN, root variables optionally given from outside."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from dbnlab.checks import require_generator
from dbnlab.errors import DataError, ParameterError
from dbnlab.model.data import RUN_COLUMN, _column_codes

if TYPE_CHECKING:
    from dbnlab.model.dbn import DBN


def draw(probs: np.ndarray, *, rng: np.random.Generator) -> np.ndarray:
    """One categorical draw per row of ``probs (n, k)`` (inverse CDF); int64 ``(n,)``.

    State ``k`` is drawn when ``cdf[k-1] <= u < cdf[k]``, so a state of probability zero (an
    empty interval) is never drawn, not even at ``u = 0`` or at ``u`` equal to a CDF value."""
    u = rng.random(probs.shape[0])
    cdf = np.cumsum(probs, axis=1)
    cdf[:, -1] = np.inf  # rounding never sends a draw past the last state
    return (cdf <= u[:, None]).sum(axis=1)


def sample(
    model: DBN,
    lengths: Any,
    *,
    rng: np.random.Generator,
    roots: pd.DataFrame | None = None,
    include_hidden: bool = False,
) -> pd.DataFrame:
    """Sample ``len(lengths)`` runs; a DataFrame of state names (categoricals) with ``run``.

    Parameters
    ----------
    lengths
        Number of steps of each run (each >= 1).
    rng
        The only source of randomness (same seed, same frame).
    roots
        Optional values for the root variables (the control inputs), one row per sampled row
        (runs one after another), one column per root variable (state names or indices, no
        NA); a ``run`` column, if present, is ignored. Roots not given are sampled.
    include_hidden
        Add the hidden variables' sampled values as columns.

    Returns ``(sum(lengths), ...)`` rows: observed columns (then hidden ones), and ``run``
    (0..R-1).
    """
    require_generator(rng)
    raw = np.asarray(lengths).reshape(-1)
    if raw.dtype == bool or not np.issubdtype(raw.dtype, np.integer):
        raise ParameterError(f"lengths must be a non-empty list of integers >= 1, got {lengths!r}")
    lengths = raw.astype(np.int64)
    if lengths.size == 0 or np.any(lengths < 1):
        raise ParameterError(f"lengths must be a non-empty list of integers >= 1, got {lengths}")
    R, T = lengths.size, int(lengths.sum())
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    vals = np.full((T, len(model.names)), -1, dtype=np.int64)
    given: set[str] = set()
    if roots is not None:
        if not isinstance(roots, pd.DataFrame):
            raise DataError(f"roots must be a DataFrame, got {type(roots).__name__}")
        extra = [c for c in roots.columns if c not in model.roots and c != RUN_COLUMN]
        if extra:
            raise DataError(f"roots has column(s) {extra} that are not root variables "
                            f"(roots: {list(model.roots)})")
        if len(roots) != T:
            raise DataError(f"roots has {len(roots)} rows, the runs have {T} in total")
        for c in roots.columns:
            if c == RUN_COLUMN:
                continue
            codes = _column_codes(model, c, roots[c])
            if np.any(codes < 0):
                row = roots.index[int(np.flatnonzero(codes < 0)[0])]
                raise DataError(f"roots column {c!r} is missing at row {row!r}")
            vals[:, model.index(c)] = codes
            given.add(c)
    order = np.argsort(-lengths, kind="stable")
    L = int(lengths.max())
    for t in range(L):
        active = order[: int(np.sum(lengths > t))]
        rows = starts[active] + t
        for n in model.initial_order if t == 0 else model.order:
            if n in given:
                continue
            if t == 0:
                idx = tuple(vals[rows, model.index(p)] for p in model.initial_parents[n])
                probs = model.initial[n][idx] if idx else np.broadcast_to(
                    model.initial[n], (rows.size, model.cardinality(n)))
            else:
                idx = tuple(vals[rows - lag, model.index(p)] for p, lag in model.parents[n])
                probs = model.transition[n][idx] if idx else np.broadcast_to(
                    model.transition[n], (rows.size, model.cardinality(n)))
            vals[rows, model.index(n)] = draw(probs, rng=rng)
    names = list(model.observed) + (list(model.hidden) if include_hidden else [])
    out = {
        n: pd.Categorical.from_codes(vals[:, model.index(n)], categories=list(model.states(n)))
        for n in names
    }
    out[RUN_COLUMN] = np.repeat(np.arange(R), lengths)
    return pd.DataFrame(out)
