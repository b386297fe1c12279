"""Exact inference over the joint hidden state of a DBN, conditioned on its observed variables.

Given the observed columns, a DBN is an input-driven HMM over the joint hidden state ``h`` (all
hidden variables together, ``K = prod(hidden cardinalities)`` states, joint index in
``model.hidden`` order, C-order). Every CPD becomes a *factor* of the rows:

- factors of ``h_t`` only (hidden CPDs without lag-1 hidden parents, observed CPDs with hidden
  parents at t): ``log_cur (T, K)``;
- factors of ``h_{t-1}`` only (observed CPDs with hidden parents at t-1 only): ``log_prev``;
- factors of the pair ``(h_{t-1}, h_t)`` (hidden transitions, observed CPDs with hidden parents
  at both t and t-1): gathered per row on the few hidden variables they involve and expanded to
  ``(K, K)`` only by blocks of rows, so that memory stays ``O(T K)`` plus one block;
- factors without hidden parents (root CPDs, ...): a constant per row.

All factors are *gathered* from the CPD tensors with index arrays precomputed once per data set
(:class:`Layout`), so an EM iteration costs a few vectorised gathers plus the time loop. The time
loop runs over steps of all runs at once: runs are sorted by length and step ``s`` of every run
still going is processed together ("time-major" layout).

Forward messages are scaled (each row's potentials are shifted by their maximum in log space,
each filtered vector is normalised), so nothing underflows at T = 10^6.

Cost per row does not grow with T: gathers, posteriors and expected counts go through the rows
by fixed-size chunks (:data:`CHUNK_ENTRIES`, :data:`PAIR_BLOCK_ENTRIES`), and the E-step keeps
its few ``(T, K)`` arrays (potentials, forward and backward messages) with the layout, reused by
the next EM iteration (:meth:`Layout.buffer`) rather than allocated afresh each time.

Missing values (``-1`` in the encoded data) are summed out exactly. A missing value nothing
present depends on (trailing rows, a variable without children) simply drops its factor. When
present values depend on it (a parent at t or t-1), its variable is *promoted* for that data
set: treated as a hidden variable clamped to its values where present, which is exact
conditioning and multiplies the joint state by its cardinality (:func:`layout`). If that would
exceed :data:`MAX_JOINT_STATES`, :class:`DataError` names column, row and run and points to the
particle filter, which handles any pattern.

Hidden-variable columns given as evidence (``hidden_evidence=True`` in
:func:`dbnlab.model.data.encode`) clamp the joint state at their rows.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import pandas as pd

from dbnlab.errors import DataError, ModelError
from dbnlab.model.data import Encoded, add_counts, encode

if TYPE_CHECKING:
    from dbnlab.model.dbn import DBN

#: Largest number of float64 entries of the in-memory pair potentials ``(C, K, K)`` of all
#: configurations (beyond it they are built by blocks of rows).
BLOCK_ENTRIES = 1 << 23
#: Largest number of float64 entries of one block of ``(rows, K, K)`` pair potentials built
#: from the configurations (block mode and the E-step's pairwise posteriors).
PAIR_BLOCK_ENTRIES = 1 << 18
#: Float64 entries of one chunk of ``(rows, K)`` working arrays: gathers, posteriors and
#: expected counts go through the rows by chunks of ``CHUNK_ENTRIES // K`` rows, so that no
#: temporary grows with T (fresh ``(T, K)`` temporaries cost page faults on every call).
CHUNK_ENTRIES = 1 << 18
#: Largest joint hidden state exact inference accepts.
MAX_JOINT_STATES = 4096
#: Largest total number of precomputed gather indices kept by a layout.
IDX_ENTRIES = 1 << 23


# ---------------------------------------------------------------------------- layout
@dataclasses.dataclass
class _Factor:
    """One CPD evaluated on the rows of one slice (initial: step 0, transition: steps >= 1)."""

    var: str
    slice: str  # "initial" | "transition"
    prev_sig: tuple[int, ...]  # hidden positions at lag 1 (sorted)
    cur_sig: tuple[int, ...]  # hidden positions at lag 0 (sorted), the child included if hidden
    base: np.ndarray  # (n,) flat CPD index with every hidden axis at state 0
    off: np.ndarray  # (n_prev_sub * n_cur_sub,) offsets of the hidden sub-states, C order
    present: np.ndarray | None  # (n,) bool: child value present (None: always)
    child_hidden: bool
    idx: np.ndarray | None = None  # (n, n_sub) base + off, kept when small


class Layout:
    """Index arrays of a data set for a model's structure (independent of the CPD values).

    Rows are kept in *time-major* order: ``tm_rows[i]`` is the data row of time-major position
    ``i``; step ``s`` occupies positions ``off[s]:off[s+1]`` and holds the runs whose length
    exceeds ``s``, longest first, so the runs of step ``s`` are a prefix of those of step
    ``s - 1``. Positions ``0:R`` are the initial slice, ``R:T`` the transitions.
    """

    def __init__(self, model: DBN, enc: Encoded) -> None:
        self.model = model
        self.enc = enc
        self.promoted: tuple[str, ...] = ()
        self.hidden = model.hidden
        self.hidden_pos = {h: i for i, h in enumerate(self.hidden)}
        self.cards = tuple(model.cardinality(h) for h in self.hidden)
        self.K = int(np.prod(self.cards)) if self.cards else 1
        if self.K > MAX_JOINT_STATES:
            raise ModelError(
                f"the joint hidden state {dict(zip(self.hidden, self.cards))} has {self.K} "
                f"states; exact inference handles up to {MAX_JOINT_STATES} (use the particle "
                "filter, fit(method='particle'))"
            )
        T, R = enc.n_rows, enc.n_runs
        self.T, self.R = T, R
        lengths = enc.lengths
        self.order = np.argsort(-lengths, kind="stable")
        self.L = int(lengths.max())
        counts = np.bincount(lengths, minlength=self.L + 1)
        self.n_step = (R - np.cumsum(counts)[: self.L]).astype(np.int64)  # runs with length > s
        self.off = np.concatenate([[0], np.cumsum(self.n_step)]).astype(np.int64)
        step = np.repeat(np.arange(self.L), self.n_step)
        within = np.arange(T) - self.off[step]
        self.run_pos = self.order[within]  # run position (0..R-1) of each time-major row
        self.tm_rows = enc.starts[self.run_pos] + step
        self.tm_prev = (self.off[step[R:] - 1] + within[R:]).astype(np.int64)  # (T-R,)
        vals = enc.values[self.tm_rows]
        prev_vals = enc.values[self.tm_rows[R:] - 1]
        self.factors: list[_Factor] = []
        for name in model.names:
            self.factors.append(self._factor(name, "initial", vals[:R], None))
            if T > R:
                self.factors.append(
                    self._factor(name, "transition", vals[R:], prev_vals)
                )
        kept = 0
        for f in self.factors:  # precomputed gathers, within a total memory budget
            if kept + f.base.size * f.off.size <= IDX_ENTRIES:
                f.idx = f.base[:, None] + f.off[None, :]
                kept += f.idx.size
        # Pair factors (hidden parents at t-1 and t) depend on the row only through their
        # observed values: evaluate them once per distinct configuration.
        self.pair_pos: dict[int, int] = {}
        for i, f in enumerate(self.factors):
            if f.slice == "transition" and f.prev_sig and f.cur_sig:
                self.pair_pos[i] = len(self.pair_pos)
        if self.pair_pos:
            keys = np.stack(
                [np.where(self.factors[i].present if self.factors[i].present is not None
                          else True, self.factors[i].base, -1) for i in self.pair_pos], axis=1)
            sizes = [int(self.factors[i].base.max(initial=0)) + 2 for i in self.pair_pos]
            if float(np.prod(np.array(sizes, dtype=float))) < 2.0**62:
                # one mixed-radix code per row: a 1-D unique is much faster than axis=0
                code = np.zeros(keys.shape[0], dtype=np.int64)
                for q, sz in enumerate(sizes):
                    code = code * sz + (keys[:, q] + 1)
                _, first, inv = np.unique(code, return_index=True, return_inverse=True)
                self.cfg_keys = keys[first]
            else:
                self.cfg_keys, inv = np.unique(keys, axis=0, return_inverse=True)
            self.cfg = inv.reshape(-1).astype(np.int64)
        else:
            self.cfg_keys = np.zeros((1, 0), dtype=np.int64)
            self.cfg = np.zeros(T - R, dtype=np.int64)
        self.C = int(self.cfg_keys.shape[0])
        self.cfg_sort = np.argsort(self.cfg, kind="stable")
        # Hidden evidence: (slice rows, hidden position, value) for clamped rows.
        self.evidence: list[tuple[np.ndarray, int, np.ndarray]] = []
        for h in self.hidden:
            j = model.index(h)
            col = vals[:, j]
            rows = np.flatnonzero(col >= 0)
            if rows.size:
                self.evidence.append((rows, self.hidden_pos[h], col[rows]))
        # Joint-state component table (K, m).
        if self.cards:
            self.hstates = np.stack(np.unravel_index(np.arange(self.K), self.cards), axis=1)
        else:
            self.hstates = np.zeros((1, 0), dtype=np.int64)
        self._work: dict[str, np.ndarray] = {}
        # CPDs whose every factor has no hidden parent or child: their expected counts do not
        # depend on the model, and the first E-step keeps them (see expected_counts)
        hidden = {(f.var, f.slice) for f in self.factors if f.prev_sig or f.cur_sig}
        self.fixed_keys = frozenset((f.var, f.slice) for f in self.factors) - hidden
        self._fixed: dict[tuple[str, str], np.ndarray] | None = None

    def buffer(self, name: str, shape: tuple[int, ...], fill: float | None = None) -> np.ndarray:
        """A float64 working array kept with the layout between calls (filled with ``fill``
        when given): EM's iterations reuse their ``(T, K)`` messages and potentials instead of
        allocating fresh memory (whose first touch costs page faults) at every E-step. Arrays
        from one call are overwritten by the next call that reuses them."""
        a = self._work.get(name)
        if a is None or a.shape != shape:
            a = self._work[name] = np.empty(shape)
        if fill is not None:
            a.fill(fill)
        return a

    def _array(self, reuse: bool, name: str, shape: tuple[int, ...], fill: float | None = None
               ) -> np.ndarray:
        if reuse:
            return self.buffer(name, shape, fill)
        return np.empty(shape) if fill is None else np.full(shape, fill)

    def rows(self, slice_: str) -> slice:
        return slice(0, self.R) if slice_ == "initial" else slice(self.R, self.T)

    def _where(self, tm_pos: int, slice_: str) -> str:
        i = tm_pos + (0 if slice_ == "initial" else self.R)
        row = int(self.tm_rows[i])
        return f"row {self.enc.index[row]!r} of run {self.enc.runs[self.run_pos[i]]!r}"

    def _factor(
        self, name: str, slice_: str, vals: np.ndarray, prev_vals: np.ndarray | None
    ) -> _Factor:
        model = self.model
        if slice_ == "initial":
            axes = [(p, 0) for p in model.initial_parents[name]] + [(name, 0)]
            shape = model.initial_shape(name)
        else:
            axes = list(model.parents[name]) + [(name, 0)]
            shape = model.transition_shape(name)
        strides = np.ones(len(shape), dtype=np.int64)
        for a in range(len(shape) - 2, -1, -1):
            strides[a] = strides[a + 1] * shape[a + 1]
        n = vals.shape[0]
        base = np.zeros(n, dtype=np.int64)
        child_hidden = model.variable(name).hidden
        present = None
        if not child_hidden:
            cv = vals[:, model.index(name)]
            if np.any(cv < 0):
                present = cv >= 0
        prev_sig: list[tuple[int, int]] = []
        cur_sig: list[tuple[int, int]] = []
        for a, (p, lag) in enumerate(axes):
            if model.variable(p).hidden:
                (prev_sig if lag else cur_sig).append((self.hidden_pos[p], int(strides[a])))
                continue
            src = prev_vals if lag else vals
            v = src[:, model.index(p)]
            miss = v < 0
            if a < len(axes) - 1 and miss.any():
                bad = np.flatnonzero(miss if present is None else miss & present)
                if bad.size:  # not reached through layout(), which promotes such variables
                    lab = f"{p}[t-1]" if lag else p
                    raise DataError(
                        f"column {p!r} is missing at {'the row before ' if lag else ''}"
                        f"{self._where(int(bad[0]), slice_)}, but {name!r} there depends on it "
                        f"(parent {lab}); exact inference marginalises only missing values "
                        "nothing present depends on — use the particle filter "
                        "(dbnlab.inference.particle / fit(method='particle')) or impute"
                    )
            base += np.where(miss, 0, v) * strides[a]
        prev_sig.sort()
        cur_sig.sort()
        psub = [self.cards[i] for i, _ in prev_sig]
        csub = [self.cards[i] for i, _ in cur_sig]
        off = np.zeros(int(np.prod(psub + csub)), dtype=np.int64)
        if psub or csub:
            grids = np.indices(psub + csub).reshape(len(psub) + len(csub), -1)
            for g, (_, st) in zip(grids, prev_sig + cur_sig):
                off += g * st
        return _Factor(
            name, slice_, tuple(i for i, _ in prev_sig), tuple(i for i, _ in cur_sig), base, off,
            present, child_hidden,
        )

    # -------------------------------------------------------------- helpers on sub-states
    def bshape(self, sig: tuple[int, ...]) -> list[int]:
        """Broadcast shape of a sub-state array over the full joint-state axes."""
        return [c if i in sig else 1 for i, c in enumerate(self.cards)]

    def reduce_to(self, arr: np.ndarray, sig: tuple[int, ...]) -> np.ndarray:
        """``(n, K)`` joint-state array summed down to ``(n, n_sub)`` over ``sig``'s variables."""
        n = arr.shape[0]
        if len(sig) == len(self.cards):
            return arr.reshape(n, -1)
        full = arr.reshape((n,) + self.cards)
        drop = tuple(1 + i for i in range(len(self.cards)) if i not in sig)
        return full.sum(axis=drop).reshape(n, -1)

    def reduce_pair_to(
        self, arr: np.ndarray, prev_sig: tuple[int, ...], cur_sig: tuple[int, ...]
    ) -> np.ndarray:
        """``(n, K, K)`` pair array summed down to ``(n, n_prev_sub * n_cur_sub)``."""
        n = arr.shape[0]
        m = len(self.cards)
        full = arr.reshape((n,) + self.cards + self.cards)
        drop = tuple(1 + i for i in range(m) if i not in prev_sig) + tuple(
            1 + m + i for i in range(m) if i not in cur_sig
        )
        return (full.sum(axis=drop) if drop else full).reshape(n, -1)


def layout(model: DBN, data: Any, *, hidden_evidence: bool = False, min_length: int = 1,
           predicting: tuple[str, ...] = ()) -> Layout:
    """Validate and encode ``data`` (DataFrame or :class:`Encoded`) and build its :class:`Layout`.

    Observed variables with a missing value that a present value depends on are *promoted*:
    treated as hidden variables clamped to their values where present (exact conditioning), so
    the joint state grows by their cardinality. ``lay.model`` is then a view of ``model`` with
    those variables hidden (same CPD tensors); ``lay.promoted`` names them. ``predicting``:
    variables forecast at every row (:func:`predict_next`), whose parents' missing values are
    summed out the same way.
    """
    if isinstance(data, Layout):
        return data
    enc = encode(model, data, hidden_evidence=hidden_evidence, min_length=min_length)
    promoted = _promotion_set(model, enc, predicting)
    if not promoted:
        return Layout(model, enc)
    view = _with_hidden(model, promoted)
    K = int(np.prod([view.cardinality(h) for h in view.hidden]))
    if K > MAX_JOINT_STATES:
        name = promoted[0]
        col = enc.values[:, model.index(name)]
        row = int(np.flatnonzero(col < 0)[0])
        run = enc.runs[int(np.searchsorted(enc.starts, row, side="right") - 1)]
        raise DataError(
            f"column {name!r} is missing at row {enc.index[row]!r} of run {run!r} (and "
            f"{list(promoted)} elsewhere) where present values depend on it; summing these out "
            f"exactly needs {K} joint states (limit {MAX_JOINT_STATES}) — use the particle "
            "filter (fit(method='particle')) or impute"
        )
    lay = Layout(view, enc)
    lay.promoted = tuple(promoted)
    return lay


def _promotion_set(model: DBN, enc: Encoded, predicting: tuple[str, ...] = ()) -> list[str]:
    """Observed variables with a missing value some present (or hidden, or ``predicting``)
    value depends on, closed under the same rule once they count as hidden."""
    vals = enc.values
    is_start = np.zeros(enc.n_rows, dtype=bool)
    is_start[enc.starts] = True
    trans = np.flatnonzero(~is_start)
    starts = enc.starts
    promoted: list[str] = []
    while True:
        new: list[str] = []
        for n in model.names:
            j = model.index(n)
            always = model.variable(n).hidden or n in promoted or n in predicting
            for rows, refs in ((starts, [(p, 0) for p in model.initial_parents[n]]),
                               (trans, list(model.parents[n]))):
                if not refs or rows.size == 0:
                    continue
                need = np.ones(rows.size, dtype=bool) if always else vals[rows, j] >= 0
                for p, lag in refs:
                    if model.variable(p).hidden or p in promoted or p in new:
                        continue
                    if np.any(need & (vals[rows - lag, model.index(p)] < 0)):
                        new.append(p)
        if not new:
            return promoted
        promoted += [p for p in dict.fromkeys(new)]


def _with_hidden(model: DBN, names: list[str]) -> DBN:
    """A view of ``model`` (same CPD dicts) in which ``names`` are hidden variables."""
    from dbnlab.model.dbn import DBN, Variable

    view = DBN.__new__(DBN)
    view.__dict__.update(model.__dict__)
    view.variables = tuple(Variable(v.name, v.states, v.hidden or v.name in names)
                           for v in model.variables)
    view._by_name = {v.name: v for v in view.variables}
    return view


# ---------------------------------------------------------------------------- potentials
LOG_WHOLE_ENTRIES = 1 << 16
"""A CPD with more entries than this has its logarithm taken on the entries a gather reads, not
on the whole table (a pooled failure hazard has ~10^7 entries, of which the data read a few
thousand); the values are the same either way."""


class _LogTable:
    """The logarithm of one CPD's entries, ravelled, read by fancy indexing (``table[idx]``)."""

    __slots__ = ("_raw", "_log")

    def __init__(self, cpd: np.ndarray) -> None:
        self._raw = np.asarray(cpd).ravel()
        self._log = None
        if self._raw.size <= LOG_WHOLE_ENTRIES:
            with np.errstate(divide="ignore"):
                self._log = np.log(self._raw)

    def __getitem__(self, idx: np.ndarray) -> np.ndarray:
        if self._log is not None:
            return self._log[idx]
        with np.errstate(divide="ignore"):
            return np.log(self._raw[idx])


def _log_tables(model: DBN) -> dict[tuple[str, str], _LogTable]:
    out = {}
    for n in model.names:
        out[(n, "transition")] = _LogTable(model.transition[n])
        out[(n, "initial")] = _LogTable(model.initial[n])
    return out


class Potentials(NamedTuple):
    """Scaled potentials of a data set under a model (time-major rows).

    ``B (T, K)`` = exp(log_cur - shift); ``Bp (T-R, K)`` = exp(log_prev - shift) or None;
    ``pair`` the pair groups on the layout's configurations,
    ``[(prev_sig, cur_sig, exp(log values - max) (C, n_sub))]``; ``P_u (C, K, K)`` the pair
    potentials of every configuration when they fit in memory (else built by blocks of rows);
    ``shift (T,)`` the log constants taken out of each row (hidden-free factors and the pair
    groups' maxima included), so that the row's true potential is ``exp(shift) * B * Bp * P``.
    """

    B: np.ndarray
    Bp: np.ndarray | None
    pair: list[tuple[tuple[int, ...], tuple[int, ...], np.ndarray]]
    P_u: np.ndarray | None
    shift: np.ndarray


def _gather(table: _LogTable, f: _Factor, lo: int = 0, hi: int | None = None) -> np.ndarray:
    """``(hi-lo, n_sub)`` values of ``table`` for factor ``f`` on its slice rows ``lo:hi``."""
    idx = f.idx[lo:hi] if f.idx is not None else f.base[lo:hi, None] + f.off[None, :]
    g = table[idx]
    if f.present is not None:
        g = np.where(f.present[lo:hi, None], g, 0.0)
    return g


def _chunks(n: int, K: int) -> list[tuple[int, int]]:
    """Consecutive row ranges ``[lo, hi)`` covering ``n`` rows, ``CHUNK_ENTRIES // K`` each."""
    size = max(1, CHUNK_ENTRIES // max(K, 1))
    return [(lo, min(n, lo + size)) for lo in range(0, n, size)]


def potentials(
    lay: Layout, model: DBN, *, only_hidden: bool = False, reuse: bool = False
) -> Potentials:
    """Gather every factor of ``model`` on ``lay``'s rows (see :class:`Potentials`).

    ``only_hidden``: keep the hidden CPDs only (the prior dynamics used by ``predict_next``).
    Factors are gathered by chunks of rows (:data:`CHUNK_ENTRIES`) straight into the ``(T, K)``
    potentials. ``reuse``: write them into the layout's working arrays (:meth:`Layout.buffer`;
    the result is valid until the next such call).
    """
    tables = _log_tables(model)
    T, R, K = lay.T, lay.R, lay.K
    log_cur = lay._array(reuse, "log_cur", (T, K), 0.0)
    const = lay._array(reuse, "shift", (T,), 0.0)
    groups: dict[tuple[str, tuple[int, ...], tuple[int, ...]], list[_Factor]] = {}
    pair_groups: dict[tuple[tuple[int, ...], tuple[int, ...]], np.ndarray] = {}
    for i, f in enumerate(lay.factors):
        if only_hidden and not f.child_hidden:
            continue
        if i in lay.pair_pos:
            key = lay.cfg_keys[:, lay.pair_pos[i]]
            g = tables[(f.var, f.slice)][np.maximum(key, 0)[:, None] + f.off[None, :]]
            g = np.where((key >= 0)[:, None], g, 0.0)
            k2 = (f.prev_sig, f.cur_sig)
            pair_groups[k2] = pair_groups[k2] + g if k2 in pair_groups else g
            continue
        groups.setdefault((f.slice, f.prev_sig, f.cur_sig), []).append(f)
    has_prev = T > R and any(k[1] for k in groups)
    log_prev = lay._array(reuse, "log_prev", (T - R, K), 0.0) if has_prev else None
    for (slice_, prev_sig, cur_sig), fs in groups.items():
        rows = lay.rows(slice_)
        for lo, hi in _chunks(rows.stop - rows.start, K):
            n = hi - lo
            g = _gather(tables[(fs[0].var, fs[0].slice)], fs[0], lo, hi)
            for f in fs[1:]:
                g += _gather(tables[(f.var, f.slice)], f, lo, hi)
            if not prev_sig and not cur_sig:
                const[rows.start + lo : rows.start + hi] += g[:, 0]
            elif not prev_sig:
                view = log_cur[rows.start + lo : rows.start + hi].reshape((n,) + lay.cards)
                view += g.reshape([n] + lay.bshape(cur_sig))
            else:
                assert log_prev is not None and not cur_sig
                view = log_prev[lo:hi].reshape((n,) + lay.cards)
                view += g.reshape([n] + lay.bshape(prev_sig))
    if not only_hidden:
        for rows, hpos, val in lay.evidence:
            bad = lay.hstates[None, :, hpos] != val[:, None]
            log_cur[rows] = np.where(bad, -np.inf, log_cur[rows])
    shift = const
    pair = []
    if pair_groups:
        pm = np.zeros(lay.C)
        for (prev_sig, cur_sig), g in pair_groups.items():
            m = g.max(axis=1)
            m = np.where(np.isfinite(m), m, 0.0)
            pm += m
            pair.append((prev_sig, cur_sig, np.exp(g - m[:, None])))
        shift[R:] += pm[lay.cfg]
    B = _shift_exp(log_cur, shift)
    Bp = None
    if log_prev is not None:
        Bp = _shift_exp(log_prev, shift[R:])
    P_u = None
    if pair and lay.C * K * K <= BLOCK_ENTRIES:
        P_u = _pair_of_configs(lay, pair, np.arange(lay.C))
    return Potentials(B, Bp, pair, P_u, shift)


def _shift_exp(logs: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """exp(logs - row max) in place; adds the row max to ``shift``."""
    m = logs.max(axis=1)
    m = np.where(np.isfinite(m), m, 0.0)
    shift += m
    logs -= m[:, None]
    np.exp(logs, out=logs)
    return logs


def _pair_of_configs(lay: Layout, pair: list, ids: np.ndarray) -> np.ndarray:
    """Scaled pair potentials ``(n, K, K)`` of configurations ``ids (n,)``."""
    n = ids.shape[0]
    out = None
    for prev_sig, cur_sig, e in pair:
        term = e[ids].reshape([n] + lay.bshape(prev_sig) + lay.bshape(cur_sig))
        if out is None:
            out = np.broadcast_to(term, (n,) + lay.cards + lay.cards).copy()
        else:
            out *= term
    assert out is not None
    return out.reshape(n, lay.K, lay.K)


def _step_blocks(lay: Layout, pot: Potentials) -> list[tuple[int, int]]:
    """Consecutive transition steps ``[s0, s1)`` whose rows fit one pair block."""
    if pot.P_u is not None or not pot.pair:
        return [(1, lay.L)] if lay.L > 1 else []
    budget = max(1, _pair_block_entries() // (lay.K * lay.K))
    blocks = []
    s = 1
    while s < lay.L:
        s1 = s + 1
        rows = lay.n_step[s]
        while s1 < lay.L and rows + lay.n_step[s1] <= budget:
            rows += lay.n_step[s1]
            s1 += 1
        blocks.append((s, s1))
        s = s1
    return blocks


def _single_tail(lay: Layout, pot: Potentials) -> int:
    """First step from which one run is left (handled by a scalar loop), ``L`` if none or when
    pair potentials are built by blocks."""
    if pot.pair and pot.P_u is None:
        return lay.L
    many = np.flatnonzero(lay.n_step > 1)
    return max(1, int(many[-1]) + 1 if many.size else 1)


def _steps(lay: Layout, pot: Potentials, *, reverse: bool = False, stop: int | None = None):
    """Yield ``(s, a, b, P)`` for every transition step ``1 <= s < stop``: transition rows
    ``a:b`` and their scaled pair potentials (``(n, K, K)``, one shared ``(K, K)`` matrix, or
    None)."""
    R = lay.R
    stop = lay.L if stop is None else stop
    blocks = [(s0_, min(s1_, stop)) for s0_, s1_ in _step_blocks(lay, pot) if s0_ < stop]
    for s0_, s1_ in reversed(blocks) if reverse else blocks:
        lo, hi = lay.off[s0_] - R, lay.off[s1_] - R
        blk = None
        if pot.pair and pot.P_u is None:
            blk = _pair_of_configs(lay, pot.pair, lay.cfg[lo:hi])
        steps = range(s1_ - 1, s0_ - 1, -1) if reverse else range(s0_, s1_)
        for s in steps:
            a = lay.off[s] - R
            b = a + lay.n_step[s]
            if not pot.pair:
                P = None
            elif blk is not None:
                P = blk[a - lo : b - lo]
            elif lay.C == 1:
                P = pot.P_u[0]
            elif b - a == 1:
                P = pot.P_u[lay.cfg[a]]  # a view: one run left at this step
            else:
                P = pot.P_u[lay.cfg[a:b]]
            yield s, a, b, P


def _propagate(prev: np.ndarray, P: np.ndarray | None) -> np.ndarray:
    """``(n, K)`` messages times the pair potentials: sum_j prev[n, j] P[n, j, k]."""
    if P is None:
        return np.broadcast_to(prev.sum(axis=1, keepdims=True), prev.shape)
    if P.ndim == 2:
        return prev @ P
    return np.matmul(prev[:, None, :], P)[:, 0, :]


def _propagate_back(v: np.ndarray, P: np.ndarray | None) -> np.ndarray:
    """``(n, K)``: sum_k P[n, j, k] v[n, k]."""
    if P is None:
        return np.broadcast_to(v.sum(axis=1, keepdims=True), v.shape)
    if P.ndim == 2:
        return v @ P.T
    return np.matmul(P, v[:, :, None])[:, :, 0]


def _row_chunks(lay: Layout) -> list[tuple[int, int]]:
    """Chunks ``[lo, hi)`` of transition rows whose ``(rows, K, K)`` arrays fit one block."""
    n = lay.T - lay.R
    size = max(1, _pair_block_entries() // (lay.K * lay.K))
    return [(lo, min(n, lo + size)) for lo in range(0, n, size)]


def _pair_block_entries() -> int:
    return min(BLOCK_ENTRIES, PAIR_BLOCK_ENTRIES)


def _pair_rows(lay: Layout, pot: Potentials, lo: int, hi: int) -> np.ndarray | None:
    """Scaled pair potentials ``(hi-lo, K, K)`` of transition rows ``lo:hi`` (None: no pair)."""
    if not pot.pair:
        return None
    if pot.P_u is not None:
        return pot.P_u[lay.cfg[lo:hi]]
    return _pair_of_configs(lay, pot.pair, lay.cfg[lo:hi])


# ---------------------------------------------------------------------------- forward / backward
class Forward(NamedTuple):
    alpha: np.ndarray  # (T, K) filtered marginals, time-major
    log_norm: np.ndarray  # (T,) log of each row's normaliser, shifts included
    norm: np.ndarray  # (T,) each row's normaliser of the scaled potentials (no shift)
    ll_runs: np.ndarray  # (R,) log-likelihood of every run (run positions)


def forward(lay: Layout, pot: Potentials, *, reuse: bool = False) -> Forward:
    """Scaled forward pass: filtered joint-state marginals and log-likelihoods (``reuse``: into
    the layout's working arrays, see :func:`potentials`)."""
    T, R = lay.T, lay.R
    alpha = lay._array(reuse, "alpha", (T, lay.K))
    norm = lay._array(reuse, "norm", (T,))
    a0 = pot.B[:R]
    norm[:R] = a0.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha[:R] = a0 / norm[:R, None]
        tail = _single_tail(lay, pot)
        if pot.P_u is not None:  # in-memory pair potentials: the plain loop (hot path of EM)
            off, nst, cfg, Pu, B, Bp = lay.off, lay.n_step, lay.cfg, pot.P_u, pot.B, pot.Bp
            shared = Pu[0] if lay.C == 1 else None
            for s in range(1, tail):
                n = int(nst[s])
                i0 = int(off[s])
                a = i0 - R
                p0 = int(off[s - 1])
                prev = alpha[p0 : p0 + n]
                if Bp is not None:
                    prev = prev * Bp[a : a + n]
                if shared is not None:
                    new = prev @ shared
                else:
                    new = np.matmul(prev[:, None, :], Pu[cfg[a : a + n]])[:, 0, :]
                new *= B[i0 : i0 + n]
                z = new.sum(axis=1)
                norm[i0 : i0 + n] = z
                np.divide(new, z[:, None], out=alpha[i0 : i0 + n])
        else:
            for s, a, b, P in _steps(lay, pot, stop=tail):
                prev = alpha[lay.off[s - 1] : lay.off[s - 1] + (b - a)]
                if pot.Bp is not None:
                    prev = prev * pot.Bp[a:b]
                new = _propagate(prev, P) * pot.B[R + a : R + b]
                z = new.sum(axis=1)
                norm[R + a : R + b] = z
                alpha[R + a : R + b] = new / z[:, None]
        if tail < lay.L:  # one run left: 1-D loop, same arithmetic
            B, Bp, cfg, Pu = pot.B, pot.Bp, lay.cfg, pot.P_u
            prev = alpha[lay.off[tail - 1]]
            for i in range(int(lay.off[tail]), T):
                a = i - R
                v = prev if Bp is None else prev * Bp[a]
                v = (v @ Pu[cfg[a]] if Pu is not None else np.full(lay.K, v.sum())) * B[i]
                z = v.sum()
                norm[i] = z
                prev = v / z
                alpha[i] = prev
        log_norm = pot.shift + np.log(norm)
    ll_runs = np.bincount(lay.run_pos, weights=log_norm, minlength=R)
    return Forward(alpha, log_norm, norm, ll_runs)


def backward(lay: Layout, pot: Potentials, fw: Forward, *, reuse: bool = False) -> np.ndarray:
    """Scaled backward messages ``beta (T, K)`` (time-major), so that alpha * beta = smoothed
    (``reuse``: into the layout's working arrays, see :func:`potentials`)."""
    R = lay.R
    beta = lay._array(reuse, "beta", (lay.T, lay.K), 1.0)
    tail = _single_tail(lay, pot)
    if tail < lay.L:  # one run left: 1-D loop, same arithmetic
        B, Bp, cfg, Pu, norm = pot.B, pot.Bp, lay.cfg, pot.P_u, fw.norm
        nxt = beta[lay.T - 1]
        for i in range(lay.T - 1, int(lay.off[tail]) - 1, -1):
            a = i - R
            v = nxt * B[i]
            v = Pu[cfg[a]] @ v if Pu is not None else np.full(lay.K, v.sum())
            if Bp is not None:
                v = v * Bp[a]
            nxt = v / norm[i]
            beta[i - 1 if i > lay.off[tail] else lay.off[tail - 1]] = nxt
    if pot.P_u is not None:  # in-memory pair potentials: the plain loop (hot path of EM)
        off, nst, cfg, Pu, B, Bp, norm = lay.off, lay.n_step, lay.cfg, pot.P_u, pot.B, pot.Bp, fw.norm
        shared_t = Pu[0].T if lay.C == 1 else None
        for s in range(tail - 1, 0, -1):
            n = int(nst[s])
            i0 = int(off[s])
            a = i0 - R
            v = beta[i0 : i0 + n] * B[i0 : i0 + n]
            if shared_t is not None:
                back = v @ shared_t
            else:
                back = np.matmul(Pu[cfg[a : a + n]], v[:, :, None])[:, :, 0]
            if Bp is not None:
                back *= Bp[a : a + n]
            p0 = int(off[s - 1])
            np.divide(back, norm[i0 : i0 + n, None], out=beta[p0 : p0 + n])
        return beta
    for s, a, b, P in _steps(lay, pot, reverse=True, stop=tail):
        rows = slice(R + a, R + b)
        back = _propagate_back(beta[rows] * pot.B[rows], P)
        if pot.Bp is not None:
            back = back * pot.Bp[a:b]
        beta[lay.off[s - 1] : lay.off[s - 1] + (b - a)] = back / fw.norm[rows, None]
    return beta


def _impossible(lay: Layout, fw: Forward) -> None:
    bad = np.flatnonzero(~np.isfinite(fw.log_norm))
    if bad.size:
        i = int(bad[0])
        raise DataError(
            f"the data has probability zero under the model at row "
            f"{lay.enc.index[int(lay.tm_rows[i])]!r} of run {lay.enc.runs[lay.run_pos[i]]!r}"
        )


def _untime(lay: Layout, arr: np.ndarray) -> np.ndarray:
    out = np.empty_like(arr)
    out[lay.tm_rows] = arr
    return out


def _marginals(lay: Layout, joint: np.ndarray) -> dict[str, np.ndarray]:
    """Marginals of the model's own hidden variables (not of promoted observed ones)."""
    rows = _untime(lay, joint)
    return {h: lay.reduce_to(rows, (i,)) for i, h in enumerate(lay.hidden)
            if h not in lay.promoted}


# ---------------------------------------------------------------------------- public API
def log_likelihood(model: DBN, data: Any, *, hidden_evidence: bool = False, per_run: bool = False) -> Any:
    """Natural log of P(all observed columns | model), summed over runs (or ``(R,)`` per run,
    in the data's run order, with ``per_run=True``). ``-inf`` for impossible data.

    A run's value is at most 0, the log of a probability: the scaled forward pass adds the logs
    of its normalisers, each 1 to rounding where a step's observations are all missing, and the
    rounding (a few 1e-15 over a run with nothing observed) is not let above 0."""
    lay = layout(model, data, hidden_evidence=hidden_evidence)
    fw = forward(lay, potentials(lay, model))
    ll = np.where(np.isnan(fw.ll_runs), -np.inf, np.minimum(fw.ll_runs, 0.0))
    return ll if per_run else float(ll.sum())


def filter_marginals(model: DBN, data: Any, *, hidden_evidence: bool = False) -> dict[str, np.ndarray]:
    """``{hidden name: (T, card)}``, row t = P(H_t | rows <= t of its run), data row order."""
    lay = layout(model, data, hidden_evidence=hidden_evidence)
    fw = forward(lay, potentials(lay, model))
    _impossible(lay, fw)
    return _marginals(lay, fw.alpha)


class Posterior(NamedTuple):
    gamma: np.ndarray  # (T, K) smoothed joint marginals, time-major
    fw: Forward
    beta: np.ndarray


def posterior(lay: Layout, model: DBN, pot: Potentials | None = None) -> Posterior:
    pot = potentials(lay, model) if pot is None else pot
    fw = forward(lay, pot)
    _impossible(lay, fw)
    beta = backward(lay, pot, fw)
    return Posterior(fw.alpha * beta, fw, beta)


def smooth_marginals(model: DBN, data: Any, *, hidden_evidence: bool = False) -> dict[str, np.ndarray]:
    """``{hidden name: (T, card)}``, row t = P(H_t | all rows of its run), data row order."""
    lay = layout(model, data, hidden_evidence=hidden_evidence)
    return _marginals(lay, posterior(lay, model).gamma)


def smooth_joint(model: DBN, data: Any, *, hidden_evidence: bool = False) -> np.ndarray:
    """``(T, K)`` smoothed marginals of the joint hidden state (``model.hidden`` order, C order)."""
    lay = layout(model, data, hidden_evidence=hidden_evidence)
    return _untime(lay, posterior(lay, model).gamma)


def smooth_pairs(model: DBN, data: Any, *, hidden_evidence: bool = False) -> np.ndarray:
    """``(T, K, K)`` pairwise smoothed marginals of the joint hidden state, data row order:
    row t (not the first of its run) is ``P(h_{t-1} = j, h_t = k | its whole run)``; the first
    row of every run is zero. Materialises ``T K^2`` numbers: for moderate data sizes (EM uses
    the same quantities by blocks, :func:`expected_counts`)."""
    lay = layout(model, data, hidden_evidence=hidden_evidence)
    pot = potentials(lay, model)
    post = posterior(lay, model, pot)
    R = lay.R
    out = np.zeros((lay.T, lay.K, lay.K))
    prevw = post.fw.alpha[lay.tm_prev]
    if pot.Bp is not None:
        prevw = prevw * pot.Bp
    after = pot.B[R:] * post.beta[R:] / post.fw.norm[R:, None]
    for lo, hi in _row_chunks(lay):
        P = _pair_rows(lay, pot, lo, hi)
        xi = prevw[lo:hi, :, None] * after[lo:hi, None, :]
        if P is not None:
            xi *= P
        out[R + lo : R + hi] = xi
    return _untime(lay, out)


def viterbi_codes(model: DBN, data: Any, *, hidden_evidence: bool = False) -> tuple[np.ndarray, float]:
    """Most probable joint hidden trajectory: joint-state codes ``(T,)`` (data row order) and
    its log joint probability with the observed data (summed over runs)."""
    lay = layout(model, data, hidden_evidence=hidden_evidence)
    pot = potentials(lay, model)
    T, R, K = lay.T, lay.R, lay.K
    with np.errstate(divide="ignore"):
        logB = np.log(pot.B)
        logBp = None if pot.Bp is None else np.log(pot.Bp)
    delta = np.empty((T, K))
    delta[:R] = logB[:R]
    back = np.zeros((T, K), dtype=np.int64)
    total_shift = pot.shift.copy()
    with np.errstate(divide="ignore"):
        for s, a, b, P in _steps(lay, pot):
            n = b - a
            prev = delta[lay.off[s - 1] : lay.off[s - 1] + n]
            if logBp is not None:
                prev = prev + logBp[a:b]
            if P is None:
                cand = np.broadcast_to(prev[:, :, None], (n, K, K))
            else:
                cand = prev[:, :, None] + np.log(P)
            arg = cand.argmax(axis=1)
            best = np.take_along_axis(cand, arg[:, None, :], axis=1)[:, 0, :]
            back[R + a : R + b] = arg
            delta[R + a : R + b] = best + logB[R + a : R + b]
    path = np.zeros(T, dtype=np.int64)
    # Backtrack from the last step; the runs whose last step is s start there.
    score = 0.0
    for s in range(lay.L - 1, -1, -1):
        n = lay.n_step[s]
        n_next = lay.n_step[s + 1] if s + 1 < lay.L else 0
        if n > n_next:  # runs whose last step is s
            last = slice(lay.off[s] + n_next, lay.off[s] + n)
            path[last] = delta[last].argmax(axis=1)
            score += float(delta[last].max(axis=1).sum())
        if n_next:
            nxt = slice(lay.off[s + 1], lay.off[s + 1] + n_next)
            path[lay.off[s] : lay.off[s] + n_next] = back[nxt][np.arange(n_next), path[nxt]]
    score += float(total_shift.sum())
    return _untime(lay, path), score


def viterbi(model: DBN, data: Any, *, hidden_evidence: bool = False) -> pd.DataFrame:
    """DataFrame aligned with the data (same index), one column per hidden variable, the state
    names of the most probable joint hidden trajectory of each run. Missing observed values
    that present ones depend on are maximised over jointly with the hidden trajectory (other
    missing values are summed out)."""
    lay = layout(model, data, hidden_evidence=hidden_evidence)
    codes, score = viterbi_codes(model, lay)
    if not np.isfinite(score):
        fw = forward(lay, potentials(lay, model))
        _impossible(lay, fw)
    comps = np.unravel_index(codes, lay.cards) if lay.cards else ()
    out = {
        h: pd.Categorical.from_codes(comps[i], categories=list(model.states(h)))
        for i, h in enumerate(lay.hidden) if h not in lay.promoted
    }
    return pd.DataFrame(out, index=lay.enc.index)


def predict_next(model: DBN, data: Any, *, hidden_evidence: bool = False) -> dict[str, np.ndarray]:
    """One-step-ahead distributions of every observed variable (see ``DBN.predict_next``).

    Row t of ``out[X]`` is ``P(X_t | rows < t of its run, root variables at t)``; the first row
    of a run uses the initial slice. Root variables are given at t, so their rows are one-hot on
    the given value (their CPD where the value is missing).

    The other observed variables at t are unknown. When one of them, ``U``, is a same-slice
    parent of a hidden variable or of another observed variable (e.g. a hidden variable that
    summarises the environment variables of its slice), it is summed out exactly, provided
    that ``U`` itself has no same-slice parent other than roots (so that, given the past, the
    unknowns are independent) and is the same-slice parent of one variable only; otherwise
    :class:`ModelError`. A missing value among those conditioned on (roots at t, observed
    variables before t) is summed out given the rest of the past, as filtering does.
    """
    targets = tuple(n for n in model.observed if n not in model.roots)
    lay = layout(model, data, hidden_evidence=hidden_evidence, predicting=targets)
    vm = lay.model  # promoted observed variables (see :func:`layout`) are hidden here
    owned = _prediction_plan(vm)
    T, R, K = lay.T, lay.R, lay.K
    fw = forward(lay, potentials(lay, model))
    _impossible(lay, fw)
    roots = set(model.roots)
    given = [(lay.hidden_pos[r], model.index(r)) for r in lay.promoted if r in roots]
    predicted = [(lay.hidden_pos[x], x) for x in lay.promoted if x not in roots]
    probs = {(n, "initial"): model.initial[n].ravel() for n in model.names} | {
        (n, "transition"): model.transition[n].ravel() for n in model.names}
    res = {n: np.zeros((T, model.cardinality(n))) for n in model.observed if n not in roots}
    for slice_ in ("initial", "transition"):
        rows = lay.rows(slice_)
        n_rows = rows.stop - rows.start
        if n_rows == 0:
            continue
        facs = {f.var: f for f in lay.factors if f.slice == slice_}
        hidden_f = [f for f in facs.values() if f.child_hidden]
        target_f = [f for f in facs.values() if not f.child_hidden and f.var not in roots]
        pair = slice_ == "transition"
        step = max(1, BLOCK_ENTRIES // (K * K if pair else K))
        for lo in range(0, n_rows, step):
            hi = min(n_rows, lo + step)
            n = hi - lo
            if pair:
                W = np.repeat(fw.alpha[lay.tm_prev[lo:hi]][:, :, None], K, axis=2)
            else:
                W = np.ones((n, K))
            full = (n,) + lay.cards + (lay.cards if pair else ())
            for f in hidden_f:
                V, psig, csig = _factor_values(lay, vm, f, lo, hi, owned, probs, facs)
                view = W.reshape(full)
                view *= V.reshape([n] + (lay.bshape(psig) if pair else []) + lay.bshape(csig))
            tm = lay.tm_rows[rows][lo:hi]
            for hpos, j in given:  # promoted roots: given at t where present
                v = lay.enc.values[tm, j]
                ok = (v[:, None] < 0) | (lay.hstates[None, :, hpos] == v[:, None])  # (n, K)
                W *= ok[:, None, :] if pair else ok
            W /= W.sum(axis=tuple(range(1, W.ndim)), keepdims=True)
            if predicted:
                wk = W.sum(axis=1) if pair else W
                for hpos, x in predicted:
                    res[x][rows.start + lo : rows.start + hi] = lay.reduce_to(wk, (hpos,))
            for f in target_f:
                V, psig, csig = _factor_values(lay, vm, f, lo, hi, owned, probs, facs)
                wsub = lay.reduce_pair_to(W, psig, csig) if pair else lay.reduce_to(W, csig)
                res[f.var][rows.start + lo : rows.start + hi] = np.einsum(
                    "ns,nsc->nc", wsub, V.reshape(n, wsub.shape[1], -1))
    out: dict[str, np.ndarray] = {}
    for n in model.observed:
        if n in roots:
            card = model.cardinality(n)
            v = lay.enc.values[lay.tm_rows, model.index(n)]
            r = np.empty((T, card))
            r[:R] = model.initial[n]
            r[R:] = model.transition[n]
            have = v >= 0
            r[have] = 0.0
            r[np.flatnonzero(have), v[have]] = 1.0
            out[n] = _untime(lay, r)
        else:
            out[n] = _untime(lay, res[n])
    return out


def _prediction_plan(model: DBN) -> dict[tuple[str, str], list[str]]:
    """``{(slice, variable): [unknown same-slice observed parents summed out in its factor]}``
    (see :func:`predict_next`); :class:`ModelError` for structures it cannot handle."""
    roots = set(model.roots)
    owned: dict[tuple[str, str], list[str]] = {}
    for slice_ in ("initial", "transition"):
        def lag0(n: str, slice_: str = slice_) -> list[str]:
            if slice_ == "initial":
                return list(model.initial_parents[n])
            return [p for p, lag in model.parents[n] if lag == 0]

        owner: dict[str, str] = {}
        for n in model.names:
            if n in roots:
                continue
            us = [p for p in lag0(n) if not model.variable(p).hidden and p not in roots]
            for u in us:
                bad = [p for p in lag0(u) if p not in roots]
                if bad:
                    raise ModelError(
                        f"exact predict_next cannot sum out {u!r} (a same-slice parent of {n!r} "
                        f"in the {slice_} slice): it has same-slice parents {bad} other than "
                        "roots (the particle filter handles this structure)"
                    )
                if u in owner:
                    raise ModelError(
                        f"exact predict_next cannot sum out {u!r}: it is a same-slice parent of "
                        f"both {owner[u]!r} and {n!r} in the {slice_} slice (the particle "
                        "filter handles this structure)"
                    )
                owner[u] = n
            if us:
                owned[(slice_, n)] = us
    return owned


def _factor_values(
    lay: Layout, model: DBN, f: _Factor, lo: int, hi: int,
    owned: dict[tuple[str, str], list[str]], probs: dict[tuple[str, str], np.ndarray],
    facs: dict[str, _Factor],
) -> tuple[np.ndarray, tuple[int, ...], tuple[int, ...]]:
    """Probabilities of factor ``f`` on slice rows ``lo:hi`` for the prediction of row t:
    ``(V (n, n_prev_sub, n_cur_sub[, card]), prev_sig, cur_sig)`` — the trailing ``card`` axis
    (every value of the child) for observed children. Unknown same-slice observed parents
    (``owned``) are summed out against their own one-step distributions."""
    table = probs[(f.var, f.slice)]
    n = hi - lo
    card = model.cardinality(f.var)
    us = owned.get((f.slice, f.var), [])
    if not us:
        if f.child_hidden:
            idx = f.idx[lo:hi] if f.idx is not None else f.base[lo:hi, None] + f.off[None, :]
            return table[idx], f.prev_sig, f.cur_sig
        return _gather_child(table, f, card, lo, hi), f.prev_sig, f.cur_sig
    if f.slice == "initial":
        axes = [(p, 0) for p in model.initial_parents[f.var]] + [(f.var, 0)]
        shape = model.initial_shape(f.var)
    else:
        axes = list(model.parents[f.var]) + [(f.var, 0)]
        shape = model.transition_shape(f.var)
    strides = np.ones(len(shape), dtype=np.int64)
    for a in range(len(shape) - 2, -1, -1):
        strides[a] = strides[a + 1] * shape[a + 1]
    qf = [facs[u] for u in us]
    usig = tuple(sorted(set(f.prev_sig).union(*(q.prev_sig for q in qf))))
    csig = f.cur_sig
    ccards = [lay.cards[i] for i in csig]
    tm = lay.tm_rows[lay.rows(f.slice)][lo:hi]
    vals = lay.enc.values
    fsig = [s_ for s_ in usig if s_ in f.prev_sig]
    fcards = [lay.cards[i] for i in fsig]
    # Flat index of the known axes, then offsets of the hidden, child and unknown axes.
    base = np.zeros(n, dtype=np.int64)
    grid_h = np.indices(fcards + ccards).reshape(len(fcards) + len(ccards), -1)
    off_h = np.zeros(grid_h.shape[1], dtype=np.int64)
    ucfg = [model.cardinality(u) for u in us]
    grid_u = np.indices(ucfg).reshape(len(us), -1)
    off_u = np.zeros(grid_u.shape[1], dtype=np.int64)
    observed_child = not f.child_hidden
    for a, (p, lag) in enumerate(axes):
        if model.variable(p).hidden:
            pos = lay.hidden_pos[p]
            g = grid_h[fsig.index(pos)] if lag else grid_h[len(fsig) + csig.index(pos)]
            off_h += g * strides[a]
        elif a == len(axes) - 1:
            continue  # observed child: every value, last axis (stride 1)
        elif lag == 0 and p in us:
            off_u += grid_u[us.index(p)] * strides[a]
        else:
            v = vals[tm - lag, model.index(p)]
            base += np.where(v >= 0, v, 0) * strides[a]
    child = np.arange(card) if observed_child else np.zeros(1, dtype=np.int64)
    # Rows share their result when the factor's known values and the unknowns' known parents
    # agree: compute once per distinct configuration.
    qbase = [qf_.base[lo:hi] - qf_.base[lo:hi] % model.cardinality(qf_.var) for qf_ in qf]
    keys = np.stack([base] + qbase, axis=1)
    _, first, inv = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    out = _sum_out_unknowns(lay, f, qf, probs, us, ucfg, usig, fsig, csig, base[first],
                            [qb[first] for qb in qbase], off_h, off_u, child)
    V = out[inv]
    if not observed_child:
        V = V[..., 0]
    return V, usig, csig


def _sum_out_unknowns(
    lay: Layout, f: _Factor, qf: list[_Factor], probs: dict[tuple[str, str], np.ndarray],
    us: list[str], ucfg: list[int], usig: tuple[int, ...], fsig: list[int],
    csig: tuple[int, ...], base: np.ndarray, qbase: list[np.ndarray], off_h: np.ndarray,
    off_u: np.ndarray, child: np.ndarray,
) -> np.ndarray:
    """``(m, n_usig_sub, n_cur_sub, n_child)``: factor ``f``'s table with its unknown parents
    summed against their distributions ``q_i`` (which depend on hidden variables at t-1), for
    ``m`` configurations. Per distinct value of the known axes the table is one matrix and the
    first sum is one matrix product over all configurations; the next ones are multiply-sums."""
    m = base.size
    table = probs[(f.var, f.slice)]
    qsig = tuple(sorted(set().union(*(q.prev_sig for q in qf))))
    qcards = [lay.cards[i] for i in qsig]
    nq = int(np.prod(qcards))
    nh, nchild = off_h.size, child.size
    nC = int(np.prod([lay.cards[i] for i in csig]))
    nfp = nh // nC
    # q_i for every configuration, on the qsig grid: (m, nq, c_i)
    qs = []
    for q, qb, cu in zip(qf, qbase, ucfg):
        vals = probs[(q.var, f.slice)][qb[:, None, None] + q.off[None, :, None]
                                       + np.arange(cu)[None, None, :]]
        shape = [m] + [c if s_ in q.prev_sig else 1 for s_, c in zip(qsig, qcards)] + [cu]
        qs.append(np.broadcast_to(vals.reshape(shape), [m] + qcards + [cu]).reshape(m, nq, cu))
    order = sorted(range(len(us)), key=lambda i: -ucfg[i])  # biggest first: shrinks fastest
    # Map (f's prev axes, qsig axes) onto the usig grid.
    ug = np.indices([lay.cards[i] for i in usig]).reshape(len(usig), -1) if usig else np.zeros(
        (0, 1), dtype=np.int64)
    idx_f = np.zeros(ug.shape[1], dtype=np.int64)
    for s_ in fsig:
        idx_f = idx_f * lay.cards[s_] + ug[usig.index(s_)]
    idx_q = np.zeros(ug.shape[1], dtype=np.int64)
    for s_ in qsig:
        idx_q = idx_q * lay.cards[s_] + ug[usig.index(s_)]
    out = np.empty((m, ug.shape[1], nC, nchild))
    bases, ginv = np.unique(base, return_inverse=True)
    for g, b in enumerate(bases):
        rows = np.flatnonzero(ginv.reshape(-1) == g)
        tab = table[b + off_h[:, None, None] + child[None, :, None] + off_u[None, None, :]]
        tab = tab.reshape([nh * nchild] + ucfg)
        # move the contraction order to the last axes, first contracted last
        perm = [0] + [1 + i for i in order[::-1]]
        tab = tab.transpose(perm)
        per = int(tab.size // ucfg[order[0]]) * nq
        chunk = max(1, (1 << 22) // max(per, 1))
        for c0 in range(0, rows.size, chunk):
            r = rows[c0 : c0 + chunk]
            k = r.size
            A = None
            for step, i in enumerate(order):
                Q = qs[i][r]  # (k, nq, c_i)
                if step == 0:
                    A = tab.reshape(-1, ucfg[i]) @ Q.transpose(2, 0, 1).reshape(ucfg[i], k * nq)
                else:
                    A = A.reshape(-1, ucfg[i], k * nq)
                    A = np.einsum("xck,ck->xk", A, Q.transpose(2, 0, 1).reshape(ucfg[i], k * nq))
            assert A is not None
            A = A.reshape(nfp, nC, nchild, k, nq).transpose(3, 0, 4, 1, 2)  # (k, nfp, nq, C, ch)
            out[r] = A[:, idx_f, idx_q]
    return out


def _gather_child(
    table: np.ndarray, f: _Factor, card: int, lo: int = 0, hi: int | None = None
) -> np.ndarray:
    """CPD rows ``(n, n_sub, card)`` of factor ``f`` for all values of its (observed) child."""
    base = f.base[lo:hi]
    # base includes the child's value: remove it (child stride 1, the last axis).
    return table[(base - base % card)[:, None, None] + f.off[None, :, None]
                 + np.arange(card)[None, None, :]]


# ---------------------------------------------------------------------------- expected counts
class Counts(NamedTuple):
    """Expected sufficient statistics of a data set under a model.

    ``transition[name]`` / ``initial[name]``: arrays shaped like the CPDs, the expected number
    of times each entry was used (parent configuration and child value); ``log_likelihood`` the
    exact log-likelihood of the data under the model the expectations were taken with. The
    counts of a CPD whose family has no hidden variable (they do not depend on the model) are
    read-only arrays, the same ones at every E-step on one layout.
    """

    transition: dict[str, np.ndarray]
    initial: dict[str, np.ndarray]
    log_likelihood: float


def expected_counts(lay: Layout, model: DBN) -> Counts:
    """E-step: expected counts of every CPD entry, hidden parents at t and t-1 included.

    Smoothed and pairwise posteriors are formed and counted by chunks of rows
    (:data:`CHUNK_ENTRIES`, pairs by :data:`PAIR_BLOCK_ENTRIES`): beyond the forward and
    backward messages and the potentials, no working array grows with the number of rows, and
    those are kept with the layout for the next E-step (:meth:`Layout.buffer`)."""
    R, K = lay.R, lay.K
    pot = potentials(lay, model, reuse=True)
    fw = forward(lay, pot, reuse=True)
    _impossible(lay, fw)
    beta = backward(lay, pot, fw, reuse=True)
    alpha = fw.alpha
    sizes = {
        (n, "transition"): int(np.prod(model.transition_shape(n))) for n in model.names
    } | {(n, "initial"): int(np.prod(model.initial_shape(n))) for n in model.names}
    fixed = lay._fixed
    acc = {k: np.zeros(v) for k, v in sizes.items() if fixed is None or k not in fixed}

    def add(f: _Factor, w: np.ndarray, lo: int, hi: int) -> None:
        """Add weights ``w (hi-lo, n_sub)`` of factor ``f``'s slice rows ``lo:hi``."""
        if f.present is not None:
            w = w * f.present[lo:hi, None]
        if f.idx is not None:
            idx = f.idx[lo:hi].ravel()
        else:
            idx = (f.base[lo:hi, None] + f.off[None, :]).ravel()
        add_counts(acc[(f.var, f.slice)], idx, w.ravel())

    pair_factors = [f for f in lay.factors if f.prev_sig and f.cur_sig]
    for slice_ in ("initial", "transition"):
        rows = lay.rows(slice_)
        fs = [f for f in lay.factors if f.slice == slice_ and not (f.prev_sig and f.cur_sig)
              and (fixed is None or (f.var, f.slice) not in fixed)]
        if not fs:
            continue
        for lo, hi in _chunks(rows.stop - rows.start, K):
            cache: dict[tuple[str, tuple[int, ...]], np.ndarray] = {}
            gamma = None
            for f in fs:
                if not f.prev_sig and not f.cur_sig:
                    w = np.ones((hi - lo, 1))
                elif not f.prev_sig:
                    key = ("cur", f.cur_sig)
                    if key not in cache:
                        if gamma is None:
                            a, b = rows.start + lo, rows.start + hi
                            gamma = alpha[a:b] * beta[a:b]
                        cache[key] = lay.reduce_to(gamma, f.cur_sig)
                    w = cache[key]
                else:
                    key = ("prev", f.prev_sig)
                    if key not in cache:
                        tp = lay.tm_prev[lo:hi]
                        cache[key] = lay.reduce_to(alpha[tp] * beta[tp], f.prev_sig)
                    w = cache[key]
                add(f, w, lo, hi)
    if pair_factors:
        n_tr = lay.T - R
        few = pot.P_u is not None and max(64, n_tr // 8) >= lay.C
        outer = np.zeros((lay.C, K, K)) if few else None
        for lo, hi in _chunks(n_tr, K):
            prevw = alpha[lay.tm_prev[lo:hi]]
            if pot.Bp is not None:
                prevw *= pot.Bp[lo:hi]
            after = pot.B[R + lo : R + hi] * beta[R + lo : R + hi]
            after /= fw.norm[R + lo : R + hi, None]
            if outer is not None:
                # Few configurations: sum the outer products per configuration (one matmul each,
                # rows sorted by configuration), then weight by the pair potentials.
                cfg = lay.cfg[lo:hi]
                srt = np.argsort(cfg, kind="stable")
                pw, af, cs = prevw[srt], after[srt], cfg[srt]
                present = np.flatnonzero(np.diff(cs, prepend=-1))
                bounds = np.append(present, cs.size)
                for j, c in enumerate(cs[present]):
                    outer[c] += pw[bounds[j] : bounds[j + 1]].T @ af[bounds[j] : bounds[j + 1]]
                continue
            step = max(1, _pair_block_entries() // (K * K))
            for a in range(lo, hi, step):
                b = min(hi, a + step)
                P = _pair_rows(lay, pot, a, b)
                assert P is not None
                P *= prevw[a - lo : b - lo, :, None]
                P *= after[a - lo : b - lo, None, :]
                xi_cache: dict[tuple[tuple[int, ...], tuple[int, ...]], np.ndarray] = {}
                for f in pair_factors:
                    key2 = (f.prev_sig, f.cur_sig)
                    if key2 not in xi_cache:
                        xi_cache[key2] = lay.reduce_pair_to(P, f.prev_sig, f.cur_sig)
                    add(f, xi_cache[key2], a, b)
        if outer is not None:
            outer *= pot.P_u
            xi_u: dict[tuple[tuple[int, ...], tuple[int, ...]], np.ndarray] = {}
            for f in pair_factors:
                key2 = (f.prev_sig, f.cur_sig)
                if key2 not in xi_u:
                    xi_u[key2] = lay.reduce_pair_to(outer, f.prev_sig, f.cur_sig)
                keys = lay.cfg_keys[:, lay.pair_pos[lay.factors.index(f)]]
                ok = keys >= 0
                idx2 = (keys[ok][:, None] + f.off[None, :]).ravel()
                add_counts(acc[(f.var, f.slice)], idx2, xi_u[key2][ok].ravel())
    first = fixed is None
    if fixed is None:
        fixed = lay._fixed = {}
    out: dict[str, dict[str, np.ndarray]] = {"transition": {}, "initial": {}}
    for k in sizes:
        name, slice_ = k
        if k in fixed:
            out[slice_][name] = fixed[k]
            continue
        shape = model.transition_shape(name) if slice_ == "transition" else model.initial_shape(name)
        out[slice_][name] = a = acc[k].reshape(shape)
        if first and k in lay.fixed_keys:
            # the same read-only array at every later E-step on this layout (what a pooled
            # CPD's fit recognises without reading it again: dbnlab.learning.pooled)
            acc[k].flags.writeable = False
            a.flags.writeable = False
            fixed[k] = a
    return Counts(out["transition"], out["initial"], float(fw.ll_runs.sum()))
