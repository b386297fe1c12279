"""Validation and integer encoding of a data frame against a model.

A data set is a pandas DataFrame with one column per observed variable of the model. Values are
state names (strings, any pandas string/object/categorical dtype) or integer state indices
(integer dtype, or float dtype holding whole numbers, e.g. an integer column with NaN). Missing
values (NaN, None, pd.NA) are marginalised by inference. An optional ``run`` column separates
independent sequences; the rows of a run must be contiguous and in time order. Without it, the
whole frame is one run.

Columns for hidden variables are refused by default (the data is meant to carry what the robot
observes). With ``hidden_evidence=True`` they are accepted and used as evidence: a non-missing
value clamps the hidden variable at that row, a missing value leaves it hidden. Exact inference
honours such evidence; it is meant for diagnostics (e.g. scoring with the simulator's ground
truth), not for ordinary learning data.

:func:`encode` returns an :class:`Encoded`: ``values`` int64 ``(T, n_vars)`` in ``model.names``
order, ``-1`` for missing or hidden; ``starts`` / ``lengths`` ``(R,)``; ``runs`` the run labels;
``index`` the frame's index. Every inference and learning function works on it.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from dbnlab.errors import DataError

if TYPE_CHECKING:
    from dbnlab.model.dbn import DBN

RUN_COLUMN = "run"
MISSING = -1


@dataclasses.dataclass(frozen=True)
class Encoded:
    """A data frame validated against a model and encoded as state indices.

    Attributes
    ----------
    values
        int64 ``(T, n_vars)``, columns in ``model.names`` order; ``-1`` for missing values and for
        hidden variables (unless given as evidence).
    starts, lengths
        int64 ``(R,)``: first row and number of rows of every run (runs follow the frame's order).
    runs
        ``(R,)`` object array of run labels (``0`` when the frame has no ``run`` column).
    index
        The frame's index, to align outputs with the input rows.
    """

    values: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray
    runs: np.ndarray
    index: pd.Index

    @property
    def n_rows(self) -> int:
        return int(self.values.shape[0])

    @property
    def n_runs(self) -> int:
        return int(self.starts.shape[0])

    def run_slices(self) -> list[slice]:
        return [slice(int(s), int(s + n)) for s, n in zip(self.starts, self.lengths)]

    def run_of_row(self) -> np.ndarray:
        """int64 ``(T,)``: the position (0..R-1) of each row's run."""
        return np.repeat(np.arange(self.n_runs), self.lengths)

    def time_in_run(self) -> np.ndarray:
        """int64 ``(T,)``: the time step of each row within its run (0 at the run's start)."""
        return np.arange(self.n_rows) - np.repeat(self.starts, self.lengths)

    def subset(self, run_positions: Any) -> Encoded:
        """The runs at the given positions (0..R-1), in that order."""
        pos = np.asarray(run_positions, dtype=np.int64).reshape(-1)
        rows = np.concatenate(
            [np.arange(self.starts[p], self.starts[p] + self.lengths[p]) for p in pos]
        ) if pos.size else np.zeros(0, dtype=np.int64)
        lengths = self.lengths[pos]
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        return Encoded(self.values[rows], starts, lengths.astype(np.int64), self.runs[pos],
                       self.index[rows])


def _column_codes(model: DBN, name: str, col: pd.Series) -> np.ndarray:
    """int64 ``(T,)`` state indices of one column, -1 where missing."""
    states = model.states(name)
    card = len(states)
    dtype = col.dtype
    if pd.api.types.is_bool_dtype(dtype):
        raise DataError(
            f"column {name!r} has boolean dtype; give state names {list(states)} or integer "
            f"indices 0..{card - 1}"
        )
    if pd.api.types.is_integer_dtype(dtype) or pd.api.types.is_float_dtype(dtype):
        arr = col.to_numpy(dtype=float, na_value=np.nan)
        missing = np.isnan(arr)
        huge = ~missing & ~(np.abs(arr) < 2**62)  # inf, or beyond any state index
        if huge.any():
            row = int(np.flatnonzero(huge)[0])
            raise DataError(
                f"column {name!r} has state index {float(arr[row])!r} at row {col.index[row]!r}, "
                f"outside 0..{card - 1} (states {list(states)})"
            )
        good = arr[~missing]
        if good.size and not np.all(good == np.round(good)):
            bad = good[good != np.round(good)][0]
            raise DataError(
                f"column {name!r} has non-integer numeric value {float(bad)!r}; give state names "
                f"{list(states)} or integer indices 0..{card - 1}"
            )
        out = np.full(arr.shape, MISSING, dtype=np.int64)
        out[~missing] = good.astype(np.int64)
        bad_mask = (out < MISSING) | (out >= card) | ((out == MISSING) & ~missing)
        if bad_mask.any():
            row = int(np.flatnonzero(bad_mask)[0])
            raise DataError(
                f"column {name!r} has state index {int(out[row])} at row {col.index[row]!r}, "
                f"outside 0..{card - 1} (states {list(states)})"
            )
        return out
    if not (
        pd.api.types.is_string_dtype(dtype)
        or pd.api.types.is_object_dtype(dtype)
        or isinstance(dtype, pd.CategoricalDtype)
    ):
        raise DataError(
            f"column {name!r} has dtype {dtype}; give state names {list(states)} or integer "
            f"indices 0..{card - 1}"
        )
    codes, uniques = pd.factorize(col, use_na_sentinel=True)
    lookup = {s: i for i, s in enumerate(states)}
    mapping = np.empty(len(uniques) + 1, dtype=np.int64)
    mapping[-1] = MISSING  # code -1 (NA) indexes the last slot
    for k, u in enumerate(np.asarray(uniques, dtype=object)):
        if isinstance(u, str):
            if u not in lookup:
                row = col.index[int(np.flatnonzero(codes == k)[0])]
                raise DataError(
                    f"column {name!r} has value {u!r} at row {row!r}, not a state of {name!r} "
                    f"(states {list(states)})"
                )
            mapping[k] = lookup[u]
        elif isinstance(u, (int, np.integer)) and not isinstance(u, (bool, np.bool_)):
            if not 0 <= int(u) < card:
                row = col.index[int(np.flatnonzero(codes == k)[0])]
                raise DataError(
                    f"column {name!r} has state index {int(u)} at row {row!r}, outside "
                    f"0..{card - 1} (states {list(states)})"
                )
            mapping[k] = int(u)
        elif isinstance(u, float) and np.isnan(u):
            mapping[k] = MISSING
        else:
            row = col.index[int(np.flatnonzero(codes == k)[0])]
            raise DataError(
                f"column {name!r} has value {u!r} of type {type(u).__name__} at row {row!r}; "
                f"give state names {list(states)} or integer indices 0..{card - 1}"
            )
    return mapping[codes]


def _runs(data: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = len(data)
    if RUN_COLUMN not in data.columns:
        return (np.zeros(1, dtype=np.int64), np.array([n], dtype=np.int64),
                np.array([0], dtype=object))
    col = data[RUN_COLUMN]
    if col.isna().any():
        row = col.index[int(np.flatnonzero(col.isna().to_numpy())[0])]
        raise DataError(f"column {RUN_COLUMN!r} is missing at row {row!r}")
    codes, uniques = pd.factorize(col, use_na_sentinel=True)
    change = np.flatnonzero(np.diff(codes) != 0) + 1
    starts = np.concatenate([[0], change]).astype(np.int64)
    block_codes = codes[starts]
    if len(np.unique(block_codes)) != len(block_codes):
        seen: set[int] = set()
        for c in block_codes:
            if c in seen:
                label = uniques[c].item() if isinstance(uniques[c], np.generic) else uniques[c]
                raise DataError(
                    f"run {label!r} appears in separate blocks of rows; the rows of a run "
                    "must be contiguous and in time order (sort by run, then time)"
                )
            seen.add(int(c))
    lengths = np.diff(np.concatenate([starts, [n]])).astype(np.int64)
    labels = np.empty(len(starts), dtype=object)
    for i, c in enumerate(block_codes):
        u = uniques[c]
        labels[i] = u.item() if isinstance(u, np.generic) else u
    return starts, lengths, labels


def add_counts(target: np.ndarray, idx: np.ndarray, weights: np.ndarray | None = None) -> None:
    """``target[i] += `` the (weighted) number of times ``i`` occurs in ``idx``, in place.

    ``target``: flat float ``(S,)``; ``idx``: int ``(M,)`` in ``[0, S)``; ``weights``: ``(M,)``
    or ``None`` (ones). The same sums, in the same order, as ``np.bincount(idx, weights,
    minlength=S)``; when ``idx`` is much shorter than the table (a pooled CPD's 10^6 rows
    visited at a few thousand) only the entries it hits are summed and added."""
    if 8 * idx.size < target.size:
        hit, inv = np.unique(idx, return_inverse=True)
        target[hit] += np.bincount(inv.reshape(-1), weights=weights, minlength=hit.size)
    else:
        target += np.bincount(idx, weights=weights, minlength=target.size)


def previous_codes(codes: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """``codes`` shifted one step down within each run: row t holds row t-1, ``-1`` at run starts.

    ``codes``: ``(T, ...)``; ``starts``: ``(R,)`` first row of each run.
    """
    prev = np.empty_like(codes)
    prev[1:] = codes[:-1]
    prev[starts] = MISSING
    return prev


def encode(
    model: DBN,
    data: pd.DataFrame | Encoded,
    *,
    hidden_evidence: bool = False,
    min_length: int = 1,
) -> Encoded:
    """Validate ``data`` against ``model`` and encode it (see the module docstring).

    Parameters
    ----------
    model
        The DBN the data is for.
    data
        A DataFrame (one column per observed variable, optional ``run`` column). An
        :class:`Encoded` is returned unchanged (after a shape check).
    hidden_evidence
        Accept columns for hidden variables and use their non-missing values as evidence.
        Refused (``DataError``) by default.
    min_length
        The shortest run allowed (learning asks for 2: a run needs a transition).

    Raises
    ------
    DataError
        Not a DataFrame, no rows, a missing or extra column (named), a value that is not a state
        of its variable (column, value and row named), a wrong dtype, a missing run label, a run
        split in several blocks or shorter than ``min_length`` (run named).
    """
    if isinstance(data, Encoded):
        _check_encoded(model, data)
        _check_lengths(data.lengths, data.runs, min_length)
        return data
    if not isinstance(data, pd.DataFrame):
        raise DataError(f"data must be a pandas DataFrame, got {type(data).__name__}")
    columns = [c for c in data.columns]
    non_str = [c for c in columns if not isinstance(c, str)]
    if non_str:
        raise DataError(f"column names must be strings, got {non_str[:5]}")
    if len(set(columns)) != len(columns):
        dupes = sorted({c for c in columns if columns.count(c) > 1})
        raise DataError(f"duplicated column(s) {dupes}")
    missing = [n for n in model.observed if n not in data.columns]
    if missing:
        raise DataError(
            f"missing column(s) {missing} for observed variable(s) of the model "
            "(use NA values for unobserved entries)"
        )
    hidden_cols = [n for n in model.hidden if n in data.columns]
    if hidden_cols and not hidden_evidence:
        raise DataError(
            f"column(s) {hidden_cols} are hidden variables of the model; drop them, or pass "
            "hidden_evidence=True to use them as evidence"
        )
    known = set(model.names) | {RUN_COLUMN}
    extra = [c for c in columns if c not in known]
    if extra:
        raise DataError(
            f"extra column(s) {extra} are not variables of the model "
            f"(variables {list(model.names)}, plus an optional {RUN_COLUMN!r} column)"
        )
    if len(data) == 0:
        raise DataError("the data frame has no rows")
    values = np.full((len(data), len(model.names)), MISSING, dtype=np.int64)
    for j, name in enumerate(model.names):
        if name in data.columns:
            values[:, j] = _column_codes(model, name, data[name])
    starts, lengths, labels = _runs(data)
    _check_lengths(lengths, labels, min_length)
    return Encoded(values, starts, lengths, labels, data.index)


def _check_encoded(model: DBN, data: Encoded) -> None:
    """An :class:`Encoded` made for ``model``: one column per variable, codes within each
    variable's states (or -1), and runs that tile the rows in order."""
    values = data.values
    if values.ndim != 2 or values.shape[1] != len(model.names):
        raise DataError(
            f"encoded data has {values.shape[1:]} columns, the model has {len(model.names)} variables"
        )
    cards = np.array([model.cardinality(n) for n in model.names], dtype=np.int64)
    bad = (values < MISSING) | (values >= cards[None, :])
    if bad.any():
        i, j = (int(k) for k in np.argwhere(bad)[0])
        raise DataError(
            f"encoded data has state index {int(values[i, j])} for {model.names[j]!r} at row {i}, "
            f"outside 0..{int(cards[j]) - 1} (encoded for another model?)"
        )
    starts, lengths = np.asarray(data.starts), np.asarray(data.lengths)
    if (starts.shape != lengths.shape or lengths.size == 0 or int(lengths.sum()) != len(values)
            or np.any(starts != np.concatenate([[0], np.cumsum(lengths)[:-1]]))):
        raise DataError(
            f"encoded data's runs (starts {starts.tolist()[:5]}..., lengths {lengths.tolist()[:5]}...) "
            f"do not tile its {len(values)} rows in order"
        )


def _check_lengths(lengths: np.ndarray, runs: np.ndarray, min_length: int) -> None:
    short = np.flatnonzero(lengths < max(min_length, 1))
    if short.size:
        k = int(short[0])
        raise DataError(
            f"run {runs[k]!r} has {int(lengths[k])} row(s); at least {max(min_length, 1)} needed"
        )


def decode_states(model: DBN, name: str, codes: np.ndarray) -> pd.Categorical:
    """State names of integer codes (``-1`` -> NA) as a Categorical over the variable's states."""
    states = list(model.states(name))
    return pd.Categorical.from_codes(np.asarray(codes, dtype=np.int64), categories=states)
