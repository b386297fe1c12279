"""Projection of belief particles through the model for every candidate decision (Algorithm 4).

For each candidate decision (one state per controllable variable, held for the whole projection)
the same N belief particles are pushed forward through the transition slice *without weighting*
(no future observation is available): every step samples each needed variable from its CPD given
its parents, collects the discounted rewards of the step's transitions, and looks up how well the
training data covered the CPD rows it used (§4.3). A particle stops when the mission status
reaches a terminal state (its *death*) or at the horizon.

The candidates and particles move together in blocks of whole candidates, each one
``(n_vars, C_block * N)`` array; the only Python loops are over blocks, time steps and variables.
The CPD tables have the controllable parents' axes outermost, so the particles of one candidate
read one contiguous part of them. The candidates share their random numbers (common random
numbers: particle i of every candidate uses the same uniforms), so differences between candidates
come from the decision, not from sampling noise.

Three exact savings, none of which changes any candidate's utility or confidence distribution:

- *barren variables* are not sampled: only the ancestors, in the two-slice graph, of the reward
  variables and of the status variable are (a variable none of them depends on, at any lag, cannot
  change a utility or a death);
- the controllable variables' contribution to every CPD row index is a per-candidate constant,
  tabulated once;
- *shared variables*, those with no controllable ancestor at any lag, take the same values under
  every candidate (common random numbers): they are projected once on the N particles, and their
  contribution to the other variables' CPD row indices is tabulated per step and particle.

*The status in expectation* (Rao-Blackwellisation; ``CompiledModel(expect_status=True)``, the
default, whenever no other variable reads the status at any lag and a control is among its
ancestors, as in the navigation models): instead of a drawn status, every particle carries the
probability of each status that is not terminal. Each step adds the probability of ending and
of failing from each of them, the status's reward in expectation, and the other variables'
rewards and well-learned rows times the probability that the particle is still going. The
other variables are drawn as before: none of them depends on the status, so their draws are
those of a particle still going. The estimates are unbiased and far less noisy: ``p_fail`` and
``p_end`` are means of per-particle probabilities, ``mean_steps`` of expected lengths. A
particle whose probability of still going falls below :data:`ROULETTE_BELOW` plays Russian
roulette on the status's uniforms, so particles stop about as soon as drawn ones would.

:func:`project_reference` is the same algorithm written as plain loops over candidates, particles,
steps and variables; with the same ``rng`` it returns the same numbers (tests, benchmark peer).
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import itertools
from typing import TYPE_CHECKING

import numpy as np

from dbnlab.checks import require_generator, require_int
from dbnlab.decision.rewards import CompiledObjective, Objective
from dbnlab.errors import ModelError, ParameterError

if TYPE_CHECKING:
    from dbnlab.model.dbn import DBN

DEFAULT_MIN_COUNT = 1.0
"""A CPD row is *well learned* when its training count (sum of the row of
``model.confidence_counts_``, the expected number of times learning used it) reaches this: by
default, a row the training data reached at least once in expectation, i.e. not a pure
pseudo-count prior."""


def relevant_variables(model: DBN, targets: tuple[str, ...]) -> tuple[str, ...]:
    """``targets`` and all their ancestors in the two-slice graph (any lag), in ``model.order``."""
    need = set(targets)
    frontier = list(targets)
    while frontier:
        name = frontier.pop()
        for parent, _lag in model.parents[name]:
            if parent not in need:
                need.add(parent)
                frontier.append(parent)
    return tuple(n for n in model.order if n in need)


def all_candidates(cards: tuple[int, ...]) -> np.ndarray:
    """int64 ``(C, n_controls)``: every combination of state indices, lexicographic order."""
    return np.array(list(itertools.product(*[range(int(c)) for c in cards])), dtype=np.int64).reshape(
        -1, len(cards)
    )


@dataclasses.dataclass
class _VarTables:
    index: int
    card: int
    rows: np.ndarray  # (n_rows, w) float64 (_row_table): per CPD row, rows flattened (parents'
    # axes: controllable first, then shared, then the other candidate-dependent ones), its
    # cumulative probabilities and its well-learned flag
    # strides and offsets are in lookup entries: a parent's row stride times q (see lookup)
    free: list[tuple[int, int, int]]  # non-controllable parents: (variable index, lag, stride)
    control_lag0: list[tuple[int, int]]  # controllable parents at lag 0: (control position, stride)
    control_lag1: list[tuple[int, int]]  # controllable parents at lag 1: (variable index, stride)
    offset: np.ndarray  # (C,) intp: lookup offset of the candidate's controls (both lags)
    offset_first: np.ndarray  # (C,) intp: lookup offset of the lag-0 controls only (first step)
    lookup: np.ndarray  # (n_rows * q,) int8 or int16 at row * q + bin: see _lookup_codes
    q: int = 64  # lookup bins per row (a power of two)
    shared: bool = False  # no ancestor is controllable: the same values under every candidate
    free_shared: list[tuple[int, int, int]] = dataclasses.field(default_factory=list)  # shared parents
    free_own: list[tuple[int, int, int]] = dataclasses.field(default_factory=list)  # candidate-dependent ones
    ok_shift: int = dataclasses.field(init=False, repr=False)  # bit of the well-learned flag
    q_shift: int = dataclasses.field(init=False, repr=False)  # log2(q): lookup index >> q_shift = row
    state_mask: int = dataclasses.field(init=False, repr=False)  # the state's bits

    def __post_init__(self) -> None:
        self.ok_shift = _ok_shift(self.card)
        self.state_mask = (1 << self.ok_shift) - 1
        self.q_shift = int(self.q).bit_length() - 1
        if 1 << self.q_shift != self.q:
            raise ValueError(f"lookup bins per row must be a power of two, got {self.q}")

    @property
    def cdf(self) -> np.ndarray:
        """``(card - 1, n_rows)`` cumulative probabilities: a view of :attr:`rows`."""
        return self.rows[:, : self.card - 1].T


_TABLE_CACHE: collections.OrderedDict[tuple, tuple[np.ndarray, np.ndarray, int]] = (
    collections.OrderedDict())
"""The sampling tables of recently compiled CPDs, by content: every objective compiled for the same
model (the behaviours of Table 2, in each worker) shares them instead of holding its own copy
(283 MB for the report model's failure hazard: its rows and its lookup codes)."""
TABLE_CACHE_SIZE = 64
"""CPD tables kept in :data:`_TABLE_CACHE` at most (least recently used first out): the
variables of a few models."""
TABLE_CACHE_BYTES = 1 << 29
"""Bytes of :data:`_TABLE_CACHE` at most (512 MiB); the newest entry is always kept."""


def _fingerprint(a: np.ndarray | None) -> tuple:
    if a is None:
        return ()
    a = np.ascontiguousarray(a)
    return (a.shape, a.dtype.str, hashlib.blake2b(memoryview(a).cast("B"), digest_size=16).hexdigest())


def _row_table(cdf: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """``(n_rows, w)`` float64: each row's cumulative probabilities (``cdf.T``, columns
    ``0 .. card - 2``), its well-learned flag (column ``card - 1``) and zeros up to ``w``, the
    smallest power of two above ``card - 1``. A gather of whole rows then reads a row's
    distribution and flag at once, and numpy's ``take`` copies 8, 16 or 32 bytes per index
    on its fast path: about 3 times faster than one gather per column."""
    c, n_rows = cdf.shape
    out = np.zeros((n_rows, 1 << c.bit_length()))
    out[:, :c] = cdf.T
    out[:, c] = ok
    return out


def _sampling_tables(cpd: np.ndarray, counts: np.ndarray | None, axes: tuple[int, ...],
                     min_count: float) -> tuple[np.ndarray, np.ndarray, int]:
    """``(rows, lookup, q)`` (:func:`_row_table`, :func:`_lookup_codes`) of a CPD whose parent axes are permuted by ``axes``
    (see :class:`_VarTables`), from :data:`_TABLE_CACHE` when the same CPD, counts, layout and
    ``min_count`` were compiled before. The arrays are shared: read-only."""
    key = (_fingerprint(cpd), _fingerprint(counts), tuple(axes), float(min_count))
    hit = _TABLE_CACHE.get(key)
    if hit is not None:
        _TABLE_CACHE.move_to_end(key)
        return hit
    cpd = np.transpose(cpd, axes)
    card = cpd.shape[-1]
    n_rows = int(np.prod(cpd.shape[:-1], dtype=np.int64))
    cdf = np.cumsum(cpd.reshape(n_rows, card), axis=1)[:, : card - 1].T.copy()
    if counts is not None:
        row_counts = np.transpose(np.asarray(counts, dtype=float), axes).reshape(n_rows, card).sum(axis=1)
        ok = (row_counts >= min_count).astype(np.intp)
    else:
        ok = np.zeros(n_rows, dtype=np.intp)
    q = _bins_per_row(n_rows)
    lookup = _lookup_codes(cdf, ok, q)
    rows = _row_table(cdf, ok)
    del cdf, ok  # rows holds both
    for a in (rows, lookup):
        a.setflags(write=False)
    _TABLE_CACHE[key] = hit = (rows, lookup, q)
    size = sum(sum(a.nbytes for a in entry[:2]) for entry in _TABLE_CACHE.values())
    while len(_TABLE_CACHE) > 1 and (len(_TABLE_CACHE) > TABLE_CACHE_SIZE or size > TABLE_CACHE_BYTES):
        _, old = _TABLE_CACHE.popitem(last=False)
        size -= sum(a.nbytes for a in old[:2])
    return hit


class CompiledModel:
    """A model, an objective and the candidate set, laid out for fast projection.

    Parameters
    ----------
    model
        The DBN (CPDs used as learned).
    objective
        Rewards, discount and terminal states.
    controls
        Names of the controllable variables (default: the model's roots).
    candidates
        int ``(C, n_controls)`` state indices (default: all combinations).
    min_count
        Training count from which a CPD row counts as well learned.
    prune
        Project one candidate per group that differs only in controls nothing projected reads
        (:attr:`projected`; the results are the same numbers); ``False`` projects every one.
    expect_status
        Carry the status in expectation where the structure allows it (module docstring;
        :attr:`status_table` says whether it does); ``False`` draws it like the others.
    """

    def __init__(
        self,
        model: DBN,
        objective: Objective,
        *,
        controls: tuple[str, ...] | None = None,
        candidates: np.ndarray | None = None,
        min_count: float = DEFAULT_MIN_COUNT,
        prune: bool = True,
        expect_status: bool = True,
    ) -> None:
        self.model = model
        self.objective = objective
        self.compiled: CompiledObjective = objective.compile(model)
        controls = tuple(model.roots if controls is None else controls)
        if not controls:
            raise ModelError("the model has no controllable variable (no root variable)")
        for c in controls:
            model.variable(c)
            if model.parents[c]:
                raise ModelError(f"controllable variable {c!r} has parents {model.parents[c]}; controls must be roots")
        self.controls = controls
        self.control_indices = tuple(model.index(c) for c in controls)
        self.control_cards = tuple(model.cardinality(c) for c in controls)
        if candidates is None:
            candidates = all_candidates(self.control_cards)
        candidates = np.asarray(candidates, dtype=np.int64)
        if candidates.ndim != 2 or candidates.shape[1] != len(controls) or candidates.shape[0] == 0:
            raise ParameterError(
                f"candidates must have shape (C, {len(controls)}) with C >= 1, got {candidates.shape}"
            )
        if np.any(candidates < 0) or np.any(candidates >= np.asarray(self.control_cards)):
            raise ParameterError(f"candidate state indices outside the controls' cardinalities {self.control_cards}")
        self.candidates = candidates
        self.min_count = float(min_count)
        counts = model.confidence_counts_
        targets = (*objective.variables, objective.status_variable)
        self.sampled_names = tuple(n for n in relevant_variables(model, targets) if n not in controls)
        control_pos = {model.index(c): k for k, c in enumerate(controls)}
        # the projection state holds only the rows it reads or writes
        rows = sorted({model.index(n) for n in self.sampled_names} | set(self.control_indices)
                      | set(self.compiled.indices) | {self.compiled.status_index})
        local = {m: i for i, m in enumerate(rows)}
        self.rows = np.asarray(rows, dtype=np.intp)
        self.local_controls = [local[i] for i in self.control_indices]
        self.local_compiled = dataclasses.replace(
            self.compiled, indices=tuple(local[i] for i in self.compiled.indices),
            status_index=local[self.compiled.status_index],
        )
        # a sampled variable is shared when no ancestor (any lag) is controllable: with common
        # random numbers its values are the same under every candidate
        depends = set(self.control_indices)
        changed = True
        while changed:
            changed = False
            for name in self.sampled_names:
                if model.index(name) not in depends and any(model.index(pa) in depends for pa, _ in model.parents[name]):
                    depends.add(model.index(name))
                    changed = True
        # candidates that differ only in controls no sampled variable or reward reads project
        # identically (common random numbers): only one of each such group is projected
        read = {model.index(pa) for n in self.sampled_names for pa, _ in model.parents[n]}
        read |= set(self.compiled.indices) | {self.compiled.status_index}
        effective = np.array([not prune or i in read for i in self.control_indices])
        _, first, inverse = np.unique(candidates[:, effective], axis=0, return_index=True,
                                      return_inverse=True)
        order = np.argsort(first, kind="stable")
        self.projected = candidates[first[order]]
        """int ``(R, n_controls)``: the candidates projected, one per group of equivalent ones."""
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        self.expand = rank[inverse.reshape(-1)]
        """int ``(C,)``: the row of :attr:`projected` whose results each candidate shares."""
        self.tables: list[_VarTables] = []
        for name in self.sampled_names:
            parents = model.parents[name]
            # rows laid out with the controllable parents outermost (the particles of one
            # candidate read one block of the tables), the other candidate-dependent ones innermost
            kind = [0 if model.index(pa) in control_pos else 2 if model.index(pa) in depends else 1
                    for pa, _ in parents]
            perm = sorted(range(len(parents)), key=kind.__getitem__)
            axes = (*perm, len(parents))
            rows, lookup, q = _sampling_tables(
                model.transition[name], counts[name] if counts is not None and name in counts else None,
                axes, self.min_count)
            card = int(model.transition[name].shape[-1])
            shape = tuple(model.transition[name].shape[a] for a in perm)
            # in lookup entries (row * q + bin)
            strides = dict(zip(perm, (st * q for st in _strides(shape))))
            free, c0, c1 = [], [], []
            offset = np.zeros(len(self.projected), dtype=np.intp)
            offset_first = np.zeros(len(self.projected), dtype=np.intp)
            for a, (parent, lag) in enumerate(parents):
                stride = strides[a]
                pi = model.index(parent)
                if pi in control_pos:
                    contribution = self.projected[:, control_pos[pi]].astype(np.intp) * int(stride)
                    offset += contribution
                    if lag == 0:
                        offset_first += contribution
                        c0.append((control_pos[pi], int(stride)))
                    else:
                        c1.append((local[pi], int(stride)))
                else:
                    free.append((local[pi], int(lag), int(stride)))
            self.tables.append(
                _VarTables(local[model.index(name)], card, rows, free, c0, c1, offset, offset_first, lookup, q)
            )
        depends = {local[m] for m in depends}
        for tab in self.tables:
            tab.shared = tab.index not in depends
            tab.free_shared = [f for f in tab.free if f[0] not in depends]
            tab.free_own = [f for f in tab.free if f[0] in depends]
        shared_rows = {t.index for t in self.tables if t.shared}
        # shared variables the rewards or the status read, held per candidate and particle
        self.materialized = sorted(
            shared_rows & ({*self.local_compiled.indices} | {self.local_compiled.status_index})
        )
        self.has_counts = counts is not None
        # the status in expectation (Rao-Blackwellised): when no other variable reads it, at
        # any lag, and it has a controllable ancestor (it is not shared), a particle carries the
        # probability of each status instead of a drawn one (module docstring)
        st = self.local_compiled.status_index
        readers = [t for t in self.tables if t.index != st and any(vi == st for vi, _, _ in t.free)]
        stab = [k for k, t in enumerate(self.tables) if t.index == st]
        self.status_table: int | None = None
        """Position in :attr:`tables` of the status variable carried in expectation, or ``None``
        (the status is drawn like the other variables)."""
        self.status_self_stride = 0
        """Lookup-entry stride of the status's own previous value in its CPD rows (0 without it)."""
        self.status_rewards: np.ndarray | None = None
        """``(n_levels, card, card)``: the reward of the status transition ``[level, old, new]``."""
        if expect_status and stab and not readers and not self.tables[stab[0]].shared:
            self.status_table = stab[0]
            tab = self.tables[stab[0]]
            self.status_self_stride = sum(stride for vi, lag, stride in tab.free if vi == st and lag == 1)
            self.status_rewards = _status_rewards(self.local_compiled, tab.card)

    @property
    def n_candidates(self) -> int:
        return int(self.candidates.shape[0])

    def candidate_states(self, k: int) -> dict[str, str]:
        """``{control: state name}`` of candidate ``k``."""
        return {
            c: self.model.states(c)[int(s)] for c, s in zip(self.controls, self.candidates[k])
        }


def _status_rewards(comp: CompiledObjective, card: int) -> np.ndarray:
    """``(n_levels, card, card)``: per level, the reward of the status going from ``old`` to
    ``new`` (``[level, old, new]``), the status's terms of :meth:`CompiledObjective.step_reward`."""
    out = np.zeros((comp.n_levels, card, card))
    change = ~np.eye(card, dtype=bool)
    for i, lv, vt, et in zip(comp.indices, comp.levels, comp.value_tables, comp.enter_tables):
        if i == comp.status_index:
            out[lv] += vt[None, :] + et[None, :] * change
    return out


def _without_status(comp: CompiledObjective) -> CompiledObjective:
    """``comp`` without the reward terms of its status variable."""
    keep = [k for k, i in enumerate(comp.indices) if i != comp.status_index]
    return dataclasses.replace(
        comp, indices=tuple(comp.indices[k] for k in keep), levels=tuple(comp.levels[k] for k in keep),
        value_tables=tuple(comp.value_tables[k] for k in keep),
        enter_tables=tuple(comp.enter_tables[k] for k in keep))


def _strides(shape: tuple[int, ...]) -> list[int]:
    """C-order strides (in elements) of an index tuple of the given shape."""
    out = [1] * len(shape)
    for i in range(len(shape) - 2, -1, -1):
        out[i] = out[i + 1] * int(shape[i + 1])
    return out


@dataclasses.dataclass(frozen=True)
class Projection:
    """Per-candidate results of one projection; every array is ``(C,)``.

    ``utility``: mean discounted utility over the N particles; ``utility_se`` its standard
    error; ``utility_levels`` / ``utility_levels_se``: ``(n_levels, C)``, the same per priority
    level of the rewards (they sum to ``utility``); ``confidence``: share of the sampled CPD rows, over all particles, steps and sampled
    variables, that were well learned; ``p_fail`` / ``p_end``: share of particles that died in
    failure / success within the horizon; ``mean_steps``: mean number of projected steps.

    Every candidate projects the same N particles with the same uniforms (common random
    numbers), so particle i under one candidate and particle i under another are a pair:
    ``particle_levels`` (``(n_levels, N, C)``) holds each particle's utility per level and
    ``particle_fail`` (bool ``(N, C)``) whether it died in failure, from which
    :func:`dbnlab.decision.ddn.choose` takes the standard errors of paired differences (``None``
    when a projection was built without them).
    """

    utility: np.ndarray
    utility_se: np.ndarray
    utility_levels: np.ndarray
    utility_levels_se: np.ndarray
    confidence: np.ndarray
    p_fail: np.ndarray
    p_end: np.ndarray
    mean_steps: np.ndarray
    n_particles: int
    horizon: int
    particle_levels: np.ndarray | None = None
    particle_fail: np.ndarray | None = None


def _check_particles(cm: CompiledModel, particles: np.ndarray) -> np.ndarray:
    p = np.asarray(particles)
    n_vars = len(cm.model.names)
    if p.ndim != 2 or p.shape[1] != n_vars or p.shape[0] == 0:
        raise ParameterError(f"particles must have shape (N, {n_vars}) with N >= 1, got {p.shape}")
    if not np.issubdtype(p.dtype, np.integer):
        raise ParameterError(f"particles must hold state indices (integers), got dtype {p.dtype}")
    cards = np.asarray([cm.model.cardinality(n) for n in cm.model.names])
    if np.any(p < 0) or np.any(p >= cards):
        raise ParameterError("particles hold state indices outside the variables' cardinalities")
    return p.astype(np.intp)


def _uniforms(rng: np.random.Generator, horizon: int, n_sampled: int, n: int) -> np.ndarray:
    """float64 ``(horizon, n_sampled, N)``: the uniforms of particle i at step k for the j-th
    sampled variable, shared by every candidate."""
    return rng.random((horizon, n_sampled, n))


QUANT_BINS = 64
"""Fewest bins per CPD row of the inverse-CDF lookup tables (a power of two, so ``floor(u * q)``
is exact); tables with few rows get more (see :func:`_bins_per_row`)."""

LOOKUP_ENTRIES = 1 << 18
"""Size up to which a lookup table gets more bins per row (fewer draws left to resolve)."""
LOOKUP_BLOCK_ENTRIES = 1 << 22
"""Lookup entries built at a time (:func:`_lookup_codes`): about 60 MB of temporaries."""


def _bins_per_row(n_rows: int) -> int:
    """Bins per row of a CPD with ``n_rows`` rows: the largest power of two from
    :data:`QUANT_BINS` to 4096 keeping the table within :data:`LOOKUP_ENTRIES`."""
    q = QUANT_BINS
    while q < 4096 and n_rows * q * 2 <= LOOKUP_ENTRIES:
        q *= 2
    return q


def _lookup_table(cdf: np.ndarray, q: int = QUANT_BINS) -> np.ndarray:
    """int8 ``(n_rows * q,)``: for bin b of row r, the state drawn by every u in
    ``[b/q, (b+1)/q)`` by inverse-CDF sampling, or -1 when a CDF step falls inside the bin.

    ``cdf``: ``(K - 1, n_rows)`` cumulative probabilities (the last, 1, left out).
    """
    n_rows = cdf.shape[1]
    if cdf.shape[0] == 0:
        return np.zeros(n_rows * q, dtype=np.int8)
    # in bin units (q is a power of two: exact), a CDF step at f counts from bin ceil(f) on
    # (f <= b: the step is at or left of the bin's left edge b / q) and falls inside bin
    # floor(f) when f is not a whole number
    f = cdf.T * q  # (n_rows, K - 1)
    first = np.clip(np.ceil(f), 0, q).astype(np.int16)
    bins = np.arange(q, dtype=np.int16)[None, :]
    table = np.zeros((n_rows, q), dtype=np.int8)
    for k in range(f.shape[1]):
        table += bins >= first[:, k : k + 1]
    fl = np.floor(f)
    r_in, k_in = np.nonzero((fl != f) & (fl >= 0) & (fl < q))
    table[r_in, fl[r_in, k_in].astype(np.int64)] = -1
    return table.reshape(-1)


def _ok_shift(card: int) -> int:
    """Bit of the well-learned flag in the lookup codes of a variable with ``card`` states."""
    return 6 if card <= 64 else 14


def _lookup_codes(cdf: np.ndarray, ok: np.ndarray, q: int) -> np.ndarray:
    """``(n_rows * q,)`` lookup codes at ``row * q + bin`` (int8, or int16 beyond 64 states),
    from the low bits up: the state :func:`_lookup_table` gives (0 where it gives -1), at bit
    ``s`` (:func:`_ok_shift`) the row's well-learned flag (``ok``: ``(n_rows,)``), and the sign
    bit set where a CDF step falls inside the bin."""
    n_rows = cdf.shape[1]
    s = _ok_shift(cdf.shape[0] + 1)
    # row-major: the draws of particles in the same row read the same cache lines
    out = np.empty((n_rows, q), dtype=np.int8 if s == 6 else np.int16)
    # rows in blocks: the temporaries of a block, not of the whole table (the report model's
    # failure hazard, 2.2 million rows x 64 bins, peaked at 2.6 GB in one piece)
    step = max(1, LOOKUP_BLOCK_ENTRIES // q)
    for r0 in range(0, n_rows, step):
        r1 = min(r0 + step, n_rows)
        table = _lookup_table(cdf[:, r0:r1], q).reshape(r1 - r0, q).astype(np.int32)
        code = np.where(table >= 0, table, -(1 << (s + 1))) + (ok[r0:r1].astype(np.int32) << s)[:, None]
        out[r0:r1] = code
    return out.reshape(-1)


def _sample(tab: _VarTables, idx: np.ndarray, u: np.ndarray, pid: np.ndarray | None, out: np.ndarray,
            ok: np.ndarray) -> None:
    """Draw the states of ``tab``'s variable into ``out`` and add the well-learned flags of their
    rows to ``ok``; ``idx`` ``(M,)``: ``row * q + bin``. Draws whose bin holds a CDF step are
    the number of CDF steps of their row at or below their uniform; ``u`` ``(N,)``: the uniforms
    of the N particles; ``pid`` ``(M,)``: the particle of each draw (None: draw j is particle j)."""
    code = tab.lookup.take(idx, mode="clip")
    np.bitwise_and(code, tab.state_mask, out=out)
    # code >> ok_shift is the flag where the code is not negative (the state sits below the
    # flag's bit) and the flag - 2 where it is (the sign bit above it): corrected below
    ok += code >> tab.ok_shift
    bad = (code < 0).nonzero()[0]
    if bad.size:
        ok[bad] += 2
        rows = tab.rows.take(idx.take(bad) >> tab.q_shift, axis=0)[:, : tab.card - 1]
        ub = u.take(bad if pid is None else pid.take(bad))
        out[bad] = (rows <= ub[:, None]).sum(axis=1)


def _shared_history(
    cm: CompiledModel, base: np.ndarray, uni: np.ndarray, bins: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """The shared variables (no controllable ancestor) projected on the N particles alone.

    ``base``: ``(n_rows, N)`` starting states (rows ``cm.rows``); ``uni``: ``(horizon, n_sampled,
    N)``; ``bins``: per sampled variable, ``(horizon, N)`` lookup bins of its uniforms. Returns
    intp ``(horizon + 1, n_rows, N)``, row 0 the start and row k + 1 the state after step k (only
    the shared variables' rows are projected), and intp ``(horizon, N)``, the cumulated number of
    well-learned shared CPD rows up to each step."""
    horizon, _, n = uni.shape
    hist = np.empty((horizon + 1, *base.shape), dtype=np.intp)
    hist[:] = base
    ok = np.zeros((horizon, n), dtype=np.intp)
    shared = [(i, tab, bins[i].copy()) for i, tab in enumerate(cm.tables) if tab.shared]
    for k in range(horizon):
        cur, before = hist[k + 1], hist[k]
        for i, tab, start in shared:
            idx = start[k]  # a row of start: overwritten in place, not read again
            for vi, lag, stride in tab.free:
                src = cur[vi] if lag == 0 else before[vi]
                if stride == 1:
                    idx += src
                else:
                    idx += src * stride
            _sample(tab, idx, uni[k, i], None, cur[tab.index], ok[k])
    return hist, np.cumsum(ok, axis=0)


@dataclasses.dataclass
class _LevelReward:
    """The reward of one priority level, tabulated over its reward variables' states:
    ``weighted[k]`` is the discounted reward of step k at the index of the mixed radix of
    ``parts`` (per reward variable, in order: its new state, then its old state when it has an
    enter reward). Above :data:`REWARD_TABLE_SIZE` entries (``weighted`` None), ``terms`` lists
    (row, value table, enter table or None) and the reward is summed per step."""

    parts: list[tuple[int, int, bool]]  # (row, cardinality, with the old state)
    weighted: np.ndarray | None  # (horizon, table size)
    terms: list[tuple[int, np.ndarray, np.ndarray | None]]


REWARD_TABLE_SIZE = 1 << 16
"""Largest joint state table of one level's reward variables."""


def _reward_plan(comp: CompiledObjective, weights: np.ndarray) -> list[_LevelReward]:
    """Per priority level, its :class:`_LevelReward`; ``weights``: ``(n_levels, horizon)``
    discount of each step. The tables hold, per joint state, the numbers of
    :meth:`CompiledObjective.step_reward` (same operations, same order)."""
    terms: list[list[tuple[int, np.ndarray, np.ndarray | None]]] = [[] for _ in range(comp.n_levels)]
    for i, lv, vt, et in zip(comp.indices, comp.levels, comp.value_tables, comp.enter_tables):
        if vt.any() or et.any():
            terms[lv].append((i, vt, et if et.any() else None))
    plan = []
    for level_terms in terms:
        parts = [(vi, vt.size, et is not None) for vi, vt, et in level_terms]
        shape = [n for _, card, old in parts for n in ((card, card) if old else (card,))]
        if not level_terms or int(np.prod(shape)) > REWARD_TABLE_SIZE:
            plan.append(_LevelReward(parts, None, level_terms))
            continue
        table = np.zeros(shape)
        axis = 0
        for _, vt, et in level_terms:
            x = np.arange(vt.size).reshape([-1 if a == axis else 1 for a in range(len(shape))])
            if vt.any():
                table = table + vt[x]
            if et is not None:
                old = np.arange(vt.size).reshape([-1 if a == axis + 1 else 1 for a in range(len(shape))])
                table = table + et[x] * (x != old)
                axis += 1
            axis += 1
        plan.append(_LevelReward(parts, weights[len(plan)][:, None] * table.reshape(1, -1), level_terms))
    return plan


def _add_rewards(util: np.ndarray, plan: list[_LevelReward], k: int, weight: np.ndarray, new: np.ndarray,
                 prev: np.ndarray, tmp: np.ndarray, scale: np.ndarray | None = None) -> None:
    """``util += weight * step reward`` of the transitions ``prev -> new`` (``(n_rows, M)``) at
    step ``k``, per level (``util``: ``(n_levels, M)``, ``weight``: ``(n_levels,)``), in the arithmetic of
    :meth:`CompiledObjective.step_reward`; ``scale`` ``(M,)``: each element's reward times it
    (the probability that its particle is still going)."""
    for lv, level in enumerate(plan):
        if level.weighted is not None:
            index = None
            for row, card, with_old in level.parts:
                if index is None and not with_old:
                    index = new[row]
                    continue
                if index is None:
                    np.multiply(new[row], card, out=tmp)
                else:
                    np.multiply(index, card, out=tmp)
                    tmp += new[row]
                    if with_old:
                        tmp *= card
                if with_old:
                    tmp += prev[row]
                index = tmp
            if scale is None:
                util[lv] += level.weighted[k].take(index)
            else:
                util[lv] += scale * level.weighted[k].take(index)
        elif level.terms:
            r = np.zeros(new.shape[1])
            for vi, vt, et in level.terms:
                if vt.any():
                    r += vt[new[vi]]
                if et is not None:
                    r += et[new[vi]] * (new[vi] != prev[vi])
            util[lv] += float(weight[lv]) * (r if scale is None else scale * r)


ROULETTE_BELOW = 0.05
"""With the status in expectation, a particle whose probability of still going falls below this
plays *Russian roulette*: it goes on with probability (its probability / this), carrying this
probability, else it stops. Unbiased (its expected weight is unchanged), and a particle stops in
about as many steps as a drawn status would stop it, instead of running to the horizon."""

BLOCK_SIZE = 8192
"""Candidates x particles projected together: a block's working arrays stay in the CPU cache."""


def project(
    cm: CompiledModel, particles: np.ndarray, *, horizon: int, rng: np.random.Generator,
    hold: int | None = None, base: np.ndarray | None = None,
) -> Projection:
    """Project ``particles`` (N, n_vars) under every candidate of ``cm`` for at most
    ``horizon`` steps (vectorised over candidates x particles, in blocks of whole candidates of
    about :data:`BLOCK_SIZE` particles).

    Sampling is exact inverse-CDF sampling (the same draws as :func:`project_reference`),
    accelerated by a lookup table of bins per CPD row; the few draws that fall in a bin holding a
    CDF step are resolved by comparing with the CDF. The shared variables (no controllable
    ancestor) take the same values under every candidate (common random numbers): they are
    projected once on the N particles, and their part of the other variables' CPD row indices is
    tabulated per step and particle. Candidates that differ only in controls that nothing
    projected reads (:attr:`CompiledModel.projected`) are projected once and share the results,
    which are the same numbers as projecting each.

    ``hold`` (with ``base``, int ``(n_controls,)`` control states): each candidate is applied
    for the first ``hold`` steps only, then the controls switch to ``base`` for the rest of
    the horizon -- a one-step lookahead over the candidates followed by a rollout of the base
    decision. ``None`` (default): every candidate is held for the whole horizon (Algorithm 4).
    """
    require_int(horizon, "horizon", minimum=1)
    require_generator(rng)
    hold, base_local = _check_hold(cm, hold, base, horizon)
    p = _check_particles(cm, particles)
    n, _ = p.shape
    c = len(cm.projected)
    comp = cm.local_compiled
    uni = _uniforms(rng, horizon, len(cm.tables), n)
    bins = [np.floor(uni[:, i] * t.q).astype(np.intp) for i, t in enumerate(cm.tables)]
    base = np.ascontiguousarray(p.T[cm.rows])
    hist, ok_shared = _shared_history(cm, base, uni, bins)
    own = [(i, t) for i, t in enumerate(cm.tables) if not t.shared]
    # (horizon, N) per own variable: bin + the shared parents' part of row * q (+ at the
    # first step, the lag-1 parents' part, read from the starting states)
    expected = cm.status_table is not None
    pre = []
    for i, tab in own:
        # the status in expectation is not drawn: its rows without a bin
        b = np.zeros_like(bins[i]) if i == cm.status_table else bins[i].copy()
        for vi, lag, stride in tab.free_shared:
            b += (hist[1:, vi] if lag == 0 else hist[:-1, vi]) * stride
        for vi, lag, stride in (*tab.free_own, *((vi, 1, s) for vi, s in tab.control_lag1)):
            if lag == 1:
                b[0] += base[vi] * stride
        pre.append(b)
    weights = comp.level_weights(horizon)  # (n_levels, horizon): discount ** k, as repeated products
    plan = _reward_plan(_without_status(comp) if expected else comp, weights)
    acc = _Accumulator(c, comp.n_levels, n, comp.failure, comp.terminal, expected)
    step = max(1, BLOCK_SIZE // n)
    block_fn = _project_block_expected if expected else _project_block
    for start in range(0, c, step):
        block_fn(cm, np.arange(start, min(start + step, c), dtype=np.intp), base, uni, hist,
                 ok_shared, own, pre, plan, weights, acc, hold, base_local)
    res = acc.result(n, horizon, len(cm.tables))
    if c == cm.n_candidates:
        return res
    e = cm.expand
    return dataclasses.replace(
        res, **{f.name: getattr(res, f.name)[..., e] for f in dataclasses.fields(res)
                if isinstance(getattr(res, f.name), np.ndarray)})


def _check_hold(cm: CompiledModel, hold: int | None, base: np.ndarray | None,
                horizon: int) -> tuple[int | None, np.ndarray | None]:
    """``(hold, base)`` checked: ``hold`` None when the candidates are held for the whole
    horizon, else a step in ``[1, horizon)``; ``base`` the base control states (intp)."""
    if hold is None:
        return None, None
    if int(hold) < 1:
        raise ParameterError(f"hold must be >= 1 step (or None: the whole horizon), got {hold}")
    if base is None:
        raise ParameterError("hold needs base: the control states applied after the held steps")
    b = np.asarray(base)
    if b.shape != (len(cm.controls),) or np.any(b < 0) or np.any(b >= np.asarray(cm.control_cards)):
        raise ParameterError(
            f"base must hold one state index per control {list(cm.controls)} within the "
            f"cardinalities {cm.control_cards}, got {base!r}")
    if int(hold) >= horizon:
        return None, None
    return int(hold), b.astype(np.intp)


def _control_offsets(cm: CompiledModel, own: list[tuple[int, _VarTables]], cands: np.ndarray, k: int,
                     hold: int | None, base: np.ndarray | None, column: bool) -> list[np.ndarray]:
    """Per own variable, the controls' part of the CPD row index at step ``k`` for the projected
    candidates ``cands``: lag-0 controls only at step 0 (the lag-1 ones come from the starting
    states), both lags the candidate's while it is held, at step ``hold`` the base's lag-0 and
    the candidate's lag-1 controls, then the base's. ``column``: ``(M, 1)`` arrays."""
    out = []
    for _, t in own:
        if k == 0:
            o = t.offset_first.take(cands)
        elif hold is None or k < hold:
            o = t.offset.take(cands)
        else:
            assert base is not None
            b0 = sum(int(base[pos]) * stride for pos, stride in t.control_lag0)
            if k == hold:
                o = b0 + (t.offset - t.offset_first).take(cands)
            else:
                b1 = sum(int(base[cm.local_controls.index(row)]) * stride for row, stride in t.control_lag1)
                o = np.full(cands.size, b0 + b1, dtype=np.intp)
        out.append(o[:, None] if column else o)
    return out


def _add_own_parents(r: np.ndarray, tab: _VarTables, k: int, new: np.ndarray, prev: np.ndarray,
                     tmp: np.ndarray, skip: int | None = None) -> None:
    """``r += `` the candidate-dependent parents' part of ``tab``'s lookup index at step ``k``
    (lag 0 from ``new``, lag 1 from ``prev``; at the first step the lag-1 part is already in the
    precomputed rows); ``skip``: a parent row left out."""
    for vi, lag, stride in tab.free_own:
        if (lag == 0 or k > 0) and vi != skip:
            src = new[vi] if lag == 0 else prev[vi]
            if stride == 1:
                r += src
            else:
                np.multiply(src, stride, out=tmp)
                r += tmp


def _block_start(cm: CompiledModel, block: np.ndarray, base: np.ndarray,
                 n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(cand, pid, prev, new)`` of a block of candidates x ``n`` particles: each element's
    candidate and particle, its starting states (``prev``) and the first step's buffer (``new``,
    the starting states with the candidate's controls)."""
    cand = np.repeat(block, n)
    pid = np.tile(np.arange(n, dtype=np.intp), block.size)
    prev = np.ascontiguousarray(base[:, pid])
    new = prev.copy()
    new[cm.local_controls] = cm.projected.T.astype(np.intp)[:, cand]
    return cand, pid, prev, new


def _project_block(cm: CompiledModel, block: np.ndarray, base: np.ndarray, uni: np.ndarray, hist: np.ndarray,
                   ok_shared: np.ndarray, own: list[tuple[int, _VarTables]], pre: list[np.ndarray],
                   plan: list[_LevelReward], weights: np.ndarray, acc: _Accumulator,
                   hold: int | None = None, base_controls: np.ndarray | None = None) -> None:
    """Project the N particles under the candidates ``block`` and add their results to ``acc``
    (see :func:`project` for the other arguments; ``base_controls``: the base control states
    after ``hold`` steps)."""
    horizon, _, n = uni.shape
    comp = cm.local_compiled
    cand, pid, prev, new = _block_start(cm, block, base, n)
    control_rows = cm.local_controls
    spare = new.copy()
    size = cand.size
    util = np.zeros((comp.n_levels, size))
    ok_sum = np.zeros(size, dtype=np.intp)
    alive = np.ones(size, dtype=bool)
    n_alive = size
    status = comp.status_index
    tmp = np.empty(size, dtype=np.intp)
    r = np.empty(size, dtype=np.intp)
    # while every particle is alive the block is a (candidate, particle) grid: the row index
    # starts as an outer sum of the candidate offset and the per-particle part
    grid = r.reshape(block.size, n)
    offsets = _control_offsets(cm, own, block, 0, hold, base_controls, True)
    switch = () if hold is None else (hold, hold + 1)
    for k in range(horizon):
        if k in switch:
            offsets = _control_offsets(cm, own, block if grid is not None else cand, k, hold,
                                       base_controls, grid is not None)
        if hold is not None and hold <= k <= hold + 2:
            # the controls switch to the base decision (each of the three buffers once)
            assert base_controls is not None
            new[control_rows] = base_controls[:, None]
        for vi in cm.materialized:
            hist[k + 1, vi].take(pid, out=new[vi], mode="clip")
        for (i, tab), pre_i, off in zip(own, pre, offsets):
            if grid is not None:
                np.add(off, pre_i[k][None, :], out=grid)
            else:
                pre_i[k].take(pid, out=r, mode="clip")
                r += off
            _add_own_parents(r, tab, k, new, prev, tmp)
            # r = each particle's row * q + the bin of its uniform
            _sample(tab, r, uni[k, i], pid, new[tab.index], ok_sum)
        _add_rewards(util, plan, k, weights[:, k], new, prev, tmp)
        if k == horizon - 1:
            acc.add(cand[alive], util[:, alive], ok_sum[alive] + ok_shared[k].take(pid[alive]),
                    k + 1, new[status][alive], pid[alive])
            break
        if k == 0:
            offsets = _control_offsets(cm, own, block, 1, hold, base_controls, True)
        dying = comp.terminal.take(new[status]) & alive
        n_dying = int(np.count_nonzero(dying))
        if n_dying:
            acc.add(cand[dying], util[:, dying], ok_sum[dying] + ok_shared[k].take(pid[dying]),
                    k + 1, new[status][dying], pid[dying])
            alive &= ~dying
            n_alive -= n_dying
            if n_alive == 0:
                break
            if n_alive < 0.8 * alive.size:
                keep = np.flatnonzero(alive)
                cand, pid, util, ok_sum = cand[keep], pid[keep], util[:, keep], ok_sum[keep]
                new = new[:, keep]
                spare = new.copy()
                prev = new.copy()
                alive = np.ones(keep.size, dtype=bool)
                tmp = np.empty(keep.size, dtype=np.intp)
                r = np.empty(keep.size, dtype=np.intp)
                grid = None
                offsets = _control_offsets(cm, own, cand, k + 1, hold, base_controls, False)
        # ok_sum of dead particles keeps growing but was flushed already
        prev, new, spare = new, spare, prev
        # controls are held: the new buffer must carry them (it may hold older rows)
        if k == 0:
            spare[control_rows] = prev[control_rows]


def _project_block_expected(cm: CompiledModel, block: np.ndarray, base: np.ndarray, uni: np.ndarray,
                            hist: np.ndarray, ok_shared: np.ndarray, own: list[tuple[int, _VarTables]],
                            pre: list[np.ndarray], plan: list[_LevelReward], weights: np.ndarray,
                            acc: _Accumulator, hold: int | None = None,
                            base_controls: np.ndarray | None = None) -> None:
    """:func:`_project_block` with the status in expectation (:attr:`CompiledModel.status_table`):
    every (candidate, particle) element carries the probability of each status that is not
    terminal instead of a drawn status; the other variables are drawn as there, their rewards and
    well-learned rows weighted by the probability that the particle is still going at the step;
    the status's reward and its absorption into ``end`` / ``fail`` are summed over the status it
    may be in (the same numbers as :func:`project_reference`). Russian roulette
    (:data:`ROULETTE_BELOW`, on the status's uniforms) stops the particles; a stopped element
    keeps its sums (every later term is weighted by its probability, 0) until it is written out."""
    horizon, _, n = uni.shape
    comp = cm.local_compiled
    st_pos = cm.status_table
    assert st_pos is not None
    st_tab = cm.tables[st_pos]
    st_row = st_tab.index
    self_stride = cm.status_self_stride
    card = st_tab.card
    going = [int(g) for g in np.flatnonzero(~comp.terminal)]  # the statuses of a particle still going
    failure = comp.failure
    ends = [int(e) for e in np.flatnonzero(comp.terminal) if e != failure]
    cand, pid, prev, new = _block_start(cm, block, base, n)
    control_rows = cm.local_controls
    size = cand.size
    util = np.zeros((comp.n_levels, size))
    ok_sum = np.zeros(size)
    steps = np.zeros(size)
    fail = np.zeros(size)
    end = np.zeros(size)
    rewards = cm.status_rewards  # (n_levels, old, new)
    assert rewards is not None
    n_levels = comp.n_levels
    st_rows = st_tab.rows  # (n_rows, w): a row's cdf and well-learned flag, read at once
    start_status = prev[st_row].copy()
    mass = np.zeros((len(going), size))  # P(status = going[g]) after the step
    alive = np.ones(size)  # the probability that the particle takes the step
    ok_step = np.zeros(size, dtype=np.intp)
    tmp = np.empty(size, dtype=np.intp)
    r = np.empty(size, dtype=np.intp)
    shared_inc = np.diff(ok_shared, axis=0, prepend=0)  # (horizon, N): shared well-learned rows per step
    # until the block is first compacted, element e is candidate e // N and particle e % N: the
    # per-particle arrays are broadcast over the candidates instead of gathered
    grid: tuple[int, int] | None = (block.size, n)
    offsets = _control_offsets(cm, own, block, 0, hold, base_controls, True)
    for k in range(horizon):
        if k == 1 or (hold is not None and k in (hold, hold + 1)):
            offsets = _control_offsets(cm, own, block if grid else cand, k, hold, base_controls, grid is not None)
        if hold is not None and hold <= k <= hold + 1:
            assert base_controls is not None
            new[control_rows] = base_controls[:, None]
        for vi in cm.materialized:
            if grid:
                np.copyto(new[vi].reshape(grid), hist[k + 1, vi][None, :])
            else:
                hist[k + 1, vi].take(pid, out=new[vi], mode="clip")
        ok_step[:] = 0
        for (i, tab), pre_i, off in zip(own, pre, offsets):
            if grid:
                np.add(off, pre_i[k][None, :], out=r.reshape(grid))
            else:
                pre_i[k].take(pid, out=r, mode="clip")
                r += off
            # the status's own previous value is summed over below, not read
            _add_own_parents(r, tab, k, new, prev, tmp, skip=st_row if i == st_pos else None)
            if i != st_pos:
                _sample(tab, r, uni[k, i], pid, new[tab.index], ok_step)
                continue
            # the status: from each status it may be in (the start at the first step)
            new_mass = np.zeros((card, size))
            for g, old in enumerate([None] if k == 0 else going):
                rows = (r if old is None else r + old * self_stride) >> tab.q_shift
                m = None if old is None else mass[g]
                got = st_rows.take(rows, axis=0)  # (size, w)
                below = None
                for j in range(card):
                    cj = got[:, j] if j < card - 1 else None
                    if j == 0:
                        pj = cj  # P(status = j | the old status)
                    else:
                        pj = cj - below if cj is not None else 1.0 - below
                    below = cj
                    if m is None:
                        new_mass[j] += pj
                        for lv in range(n_levels):  # the reward of start -> j
                            if rewards[lv, :, j].any():
                                util[lv] += weights[lv, k] * rewards[lv, start_status, j] * pj
                    else:
                        mp = m * pj
                        new_mass[j] += mp
                        for lv in range(n_levels):
                            if rewards[lv, old, j] != 0.0:
                                util[lv] += (weights[lv, k] * rewards[lv, old, j]) * mp
                flag = got[:, card - 1]
                ok_sum += flag if m is None else m * flag
        if grid:
            ok_step.reshape(grid)[:] += shared_inc[k][None, :]
        else:
            ok_step += shared_inc[k].take(pid)
        ok_sum += alive * ok_step
        _add_rewards(util, plan, k, weights[:, k], new, prev, tmp, scale=alive)
        steps += alive
        fail += new_mass[failure]
        for e in ends:
            end += new_mass[e]
        mass = new_mass[going]
        a = mass.sum(axis=0)
        low = (a > 0.0) & (a < ROULETTE_BELOW)
        if low.any():  # Russian roulette, on the status's uniforms
            u = np.broadcast_to(uni[k, st_pos], grid).reshape(-1) if grid else uni[k, st_pos].take(pid)
            lucky = u < a / ROULETTE_BELOW
            grow = low & lucky
            lost = low & ~lucky
            # one product over the rows instead of two masked assignments: mass * 1 is mass
            scale = np.ones(size)
            np.divide(ROULETTE_BELOW, a, out=scale, where=grow)
            scale[lost] = 0.0
            mass *= scale
            a = np.where(lost, 0.0, np.where(grow, ROULETTE_BELOW, a))
        alive = a
        if k == horizon - 1:
            break
        n_alive = int(np.count_nonzero(a))
        if n_alive == 0:
            break
        if n_alive < 0.8 * size:
            # write out the stopped elements (their sums are final) and keep the others
            out = a == 0.0
            acc.add_expected(cand[out], util[:, out], ok_sum[out], steps[out], fail[out], end[out], pid[out])
            keep = np.flatnonzero(~out)
            cand, pid, util, ok_sum, steps = cand[keep], pid[keep], util[:, keep], ok_sum[keep], steps[keep]
            fail, end, mass, alive = fail[keep], end[keep], mass[:, keep], alive[keep]
            new, prev = new[:, keep], prev[:, keep]
            size = keep.size
            ok_step = np.zeros(size, dtype=np.intp)
            tmp = np.empty(size, dtype=np.intp)
            r = np.empty(size, dtype=np.intp)
            grid = None
            offsets = _control_offsets(cm, own, cand, k + 1, hold, base_controls, False)
        # two buffers: the rows a step does not write (the controls held, the status that no
        # variable reads) are the same in both once the first step's buffer has the candidate's
        prev, new = new, prev
        if k == 0:
            new[control_rows] = prev[control_rows]
    acc.add_expected(cand, util, ok_sum, steps, fail, end, pid)


class _Accumulator:
    """Every (particle, candidate) result, written once when the particle stops; the
    per-candidate statistics of :meth:`result` are derived from them (the same arithmetic for
    the vectorised projection and the reference loop, whatever order the particles stop in)."""

    def __init__(self, c: int, n_levels: int, n: int, failure: int, terminal: np.ndarray,
                 expected: bool = False) -> None:
        self.util = np.zeros((n_levels, n, c))
        self.ok = np.zeros((n, c))
        self.steps = np.zeros((n, c))
        # with the status in expectation: each particle's probability of failing / ending
        self.fail = np.zeros((n, c), dtype=float if expected else bool)
        self.end = np.zeros((n, c), dtype=float if expected else bool)
        self.failure = failure
        self.terminal = terminal

    def add_expected(self, cand: np.ndarray, util: np.ndarray, ok: np.ndarray, steps: np.ndarray,
                     fail: np.ndarray, end: np.ndarray, pid: np.ndarray) -> None:
        """As :meth:`add`, with the status in expectation: ``steps`` the expected number of
        steps, ``fail`` / ``end`` the probabilities of having failed / ended (``(M,)`` each)."""
        self.util[:, pid, cand] = util
        self.ok[pid, cand] = ok
        self.steps[pid, cand] = steps
        self.fail[pid, cand] = fail
        self.end[pid, cand] = end

    def add(self, cand: np.ndarray, util: np.ndarray, ok: np.ndarray, steps: np.ndarray | int,
            status: np.ndarray, pid: np.ndarray) -> None:
        """Particles ``pid`` under candidates ``cand`` (``(M,)`` each) stopped after ``steps``
        with ``status``, utilities ``(n_levels, M)`` and ``ok`` well-learned rows."""
        self.util[:, pid, cand] = util
        self.ok[pid, cand] = ok
        self.steps[pid, cand] = steps
        is_fail = status == self.failure
        self.fail[pid, cand] = is_fail
        self.end[pid, cand] = self.terminal[status] & ~is_fail

    def result(self, n: int, horizon: int, n_sampled: int) -> Projection:
        levels = self.util.mean(axis=1)
        se_levels = self.util.std(axis=1) / np.sqrt(max(n - 1, 1))
        total = self.util.sum(axis=0)
        conf = self.ok.sum(axis=0) / np.maximum(self.steps.sum(axis=0) * max(n_sampled, 1), 1)
        return Projection(
            utility=total.mean(axis=0), utility_se=total.std(axis=0) / np.sqrt(max(n - 1, 1)),
            utility_levels=levels, utility_levels_se=se_levels, confidence=conf,
            p_fail=self.fail.mean(axis=0), p_end=self.end.mean(axis=0),
            mean_steps=self.steps.mean(axis=0), n_particles=n, horizon=horizon,
            particle_levels=self.util, particle_fail=self.fail,
        )


def project_reference(
    cm: CompiledModel, particles: np.ndarray, *, horizon: int, rng: np.random.Generator,
    hold: int | None = None, base: np.ndarray | None = None,
) -> Projection:
    """The same projection as :func:`project`, as plain loops over candidates, particles,
    steps and variables, reading the model's CPD tensors directly (test oracle and benchmark
    peer). Same ``rng`` state, same results."""
    if horizon < 1:
        raise ParameterError(f"horizon must be >= 1 step, got {horizon}")
    hold, base_controls = _check_hold(cm, hold, base, horizon)
    p = _check_particles(cm, particles)
    model = cm.model
    comp = cm.compiled
    n = p.shape[0]
    c = cm.n_candidates
    uni = _uniforms(rng, horizon, len(cm.tables), n)
    counts = model.confidence_counts_
    sampled = [(model.index(s), s) for s in cm.sampled_names]
    parent_idx = {s: [(model.index(q), lag) for q, lag in model.parents[s]] for s in cm.sampled_names}
    expected = cm.status_table is not None
    acc = _Accumulator(c, comp.n_levels, n, comp.failure, comp.terminal, expected)
    discounts = comp.level_discounts
    if expected:
        status_vi = comp.status_index
        others = _without_status(comp)
        rewards = cm.status_rewards  # the same tables over local or model indices
        going = ~comp.terminal
        status_j = cm.status_table
        ends = np.flatnonzero(comp.terminal & (np.arange(comp.terminal.size) != comp.failure))
    for ci in range(c):
        for i in range(n):
            prev = [int(v) for v in p[i]]
            cur = list(prev)
            for pos, vi in enumerate(cm.control_indices):
                cur[vi] = int(cm.candidates[ci, pos])
            util = np.zeros(comp.n_levels)
            ok = 0
            weight = np.ones(comp.n_levels)
            k_done = 0
            if expected:
                # the status's distribution before the step: the start's at the first step
                mass = np.zeros(len(comp.terminal))
                mass[cur[status_vi]] = 1.0
                fail = end = steps = 0.0
                ok = 0.0
            for k in range(horizon):
                if k == hold:
                    assert base_controls is not None
                    for pos, vi in enumerate(cm.control_indices):
                        cur[vi] = int(base_controls[pos])
                if expected:
                    alive = float(mass.sum())
                    step_ok = 0
                    new_mass = np.zeros_like(mass)
                    r = np.zeros(comp.n_levels)
                    for j, (vi, name) in enumerate(sampled):
                        if vi == status_vi:
                            for old in np.flatnonzero(mass):
                                key = tuple(int(old) if (q, lag) == (vi, 1) else cur[q] if lag == 0 else prev[q]
                                            for q, lag in parent_idx[name])
                                probs = model.transition[name][key]
                                new_mass += mass[old] * probs
                                r += mass[old] * (rewards[:, old, :] @ probs)
                                if counts is not None and name in counts and float(np.sum(counts[name][key])) >= cm.min_count:
                                    ok += mass[old]
                            continue
                        key = tuple(cur[q] if lag == 0 else prev[q] for q, lag in parent_idx[name])
                        probs = model.transition[name][key]
                        cdf = np.cumsum(probs)
                        cur[vi] = int(np.searchsorted(cdf[:-1], uni[k, j, i], side="right"))
                        if counts is not None and name in counts and float(np.sum(counts[name][key])) >= cm.min_count:
                            step_ok += 1
                    ok += alive * step_ok
                    cur[status_vi] = prev[status_vi]  # not drawn: no other variable reads it
                    r += alive * others.step_reward(np.array(cur)[:, None], np.array(prev)[:, None])[:, 0]
                    util += weight * r
                    weight = weight * discounts
                    steps += alive
                    fail += float(new_mass[comp.failure])
                    end += float(new_mass[ends].sum(axis=0) if ends.size != 1 else new_mass[ends[0]])
                    mass = np.where(going, new_mass, 0.0)
                    a = mass.sum()
                    if 0.0 < a < ROULETTE_BELOW:  # Russian roulette, on the status's uniform
                        if uni[k, status_j, i] < a / ROULETTE_BELOW:
                            mass = mass * (ROULETTE_BELOW / a)
                        else:
                            a = 0.0
                    if a <= 0.0:
                        break
                    prev = list(cur)
                    continue
                for j, (vi, name) in enumerate(sampled):
                    key = tuple(cur[q] if lag == 0 else prev[q] for q, lag in parent_idx[name])
                    probs = model.transition[name][key]
                    cdf = np.cumsum(probs)
                    x = int(np.searchsorted(cdf[:-1], uni[k, j, i], side="right"))
                    cur[vi] = x
                    if counts is not None and name in counts and float(np.sum(counts[name][key])) >= cm.min_count:
                        ok += 1
                r = np.zeros(comp.n_levels)
                for vi, lv, vt, et in zip(comp.indices, comp.levels, comp.value_tables, comp.enter_tables):
                    r[lv] += vt[cur[vi]] + (et[cur[vi]] if cur[vi] != prev[vi] else 0.0)
                util += weight * r
                weight = weight * discounts
                k_done = k + 1
                if comp.terminal[cur[comp.status_index]]:
                    break
                prev = list(cur)
            if expected:
                acc.add_expected(np.array([ci]), util[:, None], np.array([ok]), np.array([steps]),
                                 np.array([fail]), np.array([end]), np.array([i]))
                continue
            status = cur[comp.status_index]
            acc.add(np.array([ci]), util[:, None], np.array([ok]), k_done, np.array([status]),
                    np.array([i]))
    return acc.result(n, horizon, len(cm.tables))
