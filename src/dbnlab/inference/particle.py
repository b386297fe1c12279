"""Particle filter over all the variables of a DBN (§3.1 of the paper).

A particle is one joint value of every variable of the current slice: particles are int arrays
``(N, n_vars)`` in ``model.names`` order. One time step (:func:`propagate`):

1. *propagate*: every variable, in the topological order of its slice, is drawn from its CPD
   given the particle's values of its parents at t (already drawn) and t-1 (the previous
   particle) — except observed variables, which are *clamped* to their observed value;
2. *weight*: the log-weight of a particle grows by the log CPD probability of every clamped
   variable (the "likelihood weighting" form of propagate + weight: the proposal is the model's
   prior for the unobserved variables, the weight the model's probability of the observed ones);
3. *resample* (:mod:`dbnlab.inference.resampling`) when the effective sample size falls below
   ``ess_threshold * N``.

A missing observation (``-1``) is simply not clamped: the variable is sampled like a hidden one.
A hidden variable given a value (evidence) is clamped like an observed one. The product of the
per-step mean weights is an unbiased estimate of P(observed values), whose log is reported.

Runs are filtered independently but all at once: the particles of every run still going at step
t are stacked (run-major, ``(R_t * N, ...)``) and propagated with one gather per variable. Two
shortcuts keep this cheap on the paper-sized model. Internally a particle stores only the
*latent* columns (hidden variables and observed columns with missing values); fully observed
columns are read from the data. And the weight factors of observed variables are computed per run
on the few joint values of their latent parents (a table ``(R, K)``), then gathered per particle,
so that a model with 19 observed and 2 hidden variables costs a handful of gathers per step.

APIs
----
- online: :class:`ParticleFilter` — ``start(obs)``, ``step(obs)``, ``particles``,
  ``log_weights``, ``marginals``, ``log_likelihood``, ``sample(M, rng=...)``, ``copy()``;
- batch: :func:`particle_filter` (marginals, log-likelihood estimate, ESS) and
  :func:`filter_marginals` (``{hidden name: (T, card)}``, what ``model.filter`` returns);
- :func:`run_filter`, the batch engine with a per-step hook, used by the particle EM.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from dbnlab.checks import require_generator, require_int
from dbnlab.errors import DataError, ParameterError
from dbnlab.inference import resampling as rs

if TYPE_CHECKING:
    from dbnlab.model.data import Encoded
    from dbnlab.model.dbn import DBN

__all__ = [
    "ParticleFilter",
    "ParticleFilterResult",
    "filter_marginals",
    "particle_filter",
    "run_filter",
]


# ============================================================================ compiled tables
@dataclasses.dataclass(frozen=True)
class CompiledCPD:
    """One CPD prepared for gathers.

    ``table`` is ``(n_configs, card)``: the CPD with its parent axes flattened in C order, so that
    the row of a parent configuration ``v`` is ``sum(v[k] * strides[k])``. ``parents`` are
    ``(column, lag)`` pairs in the CPD's parent order. ``cum_cols`` ``(card - 1, n_configs)``:
    the cumulative probabilities of the first ``card - 1`` values, one contiguous row per value
    (sampling by ``card - 1`` one-dimensional gathers is faster than gathering rows).
    """

    col: int
    card: int
    parents: tuple[tuple[int, int], ...]
    parent_cards: tuple[int, ...]
    strides: tuple[int, ...]
    table: np.ndarray
    log_table: np.ndarray
    cum_cols: np.ndarray

    @property
    def flat_log(self) -> np.ndarray:
        return self.log_table.reshape(-1)


@dataclasses.dataclass(frozen=True)
class CompiledSlice:
    """The CPDs of one slice (initial or transition) in topological order."""

    cpds: tuple[CompiledCPD, ...]


def _c_strides(cards: Sequence[int]) -> tuple[int, ...]:
    out = [1] * len(cards)
    for k in range(len(cards) - 2, -1, -1):
        out[k] = out[k + 1] * int(cards[k + 1])
    return tuple(out)


def compile_model(model: DBN) -> tuple[CompiledSlice, CompiledSlice]:
    """The initial and transition slices of ``model`` as :class:`CompiledSlice` objects."""
    idx = {n: i for i, n in enumerate(model.names)}
    slices = []
    for label in ("initial", "transition"):
        cpds = []
        order = model.initial_order if label == "initial" else model.order
        for name in order:
            if label == "initial":
                parents = tuple((idx[p], 0) for p in model.initial_parents[name])
                cpd = model.initial[name]
            else:
                parents = tuple((idx[p], lag) for p, lag in model.parents[name])
                cpd = model.transition[name]
            pcards = tuple(int(c) for c in cpd.shape[:-1])
            card = int(cpd.shape[-1])
            table = np.ascontiguousarray(cpd, dtype=float).reshape(-1, card)
            with np.errstate(divide="ignore"):
                log_table = np.log(table)
            cum_cols = np.ascontiguousarray(np.cumsum(table, axis=1)[:, :-1].T)
            cpds.append(CompiledCPD(idx[name], card, parents, pcards, _c_strides(pcards),
                                    table, log_table, cum_cols))
        slices.append(CompiledSlice(tuple(cpds)))
    return slices[0], slices[1]


# ============================================================================ per-pattern plans
@dataclasses.dataclass(frozen=True)
class Signature:
    """A set of latent ``(column, lag)`` members and the enumeration of their joint values.

    Code of a joint value ``v``: ``sum(v[m] * mults[m])`` (C order over ``cards``).
    """

    members: tuple[tuple[int, int], ...]
    cards: tuple[int, ...]
    mults: tuple[int, ...]

    @property
    def size(self) -> int:
        return int(np.prod(self.cards, dtype=np.int64))

    def digits(self) -> np.ndarray:
        """``(size, n_members)`` the joint value of every code."""
        if not self.members:
            return np.zeros((1, 0), dtype=np.int64)
        grids = np.meshgrid(*[np.arange(c) for c in self.cards], indexing="ij")
        return np.stack([g.ravel() for g in grids], axis=1).astype(np.int64)


def make_signature(members: Sequence[tuple[int, int]], cards: Sequence[int]) -> Signature:
    """The signature of latent ``(column, lag)`` members; ``cards`` indexed by column."""
    members = tuple(sorted(set(members)))
    cs = tuple(int(cards[m[0]]) for m in members)
    return Signature(members, cs, _c_strides(cs))


@dataclasses.dataclass(frozen=True)
class Step:
    """How one CPD is evaluated under a latent pattern.

    ``obs_parents`` / ``lat_parents``: ``(column, lag, stride)`` of the parents read from the data
    (observed in every run) and from the particles. ``latent``: the variable itself is sampled
    (in the runs where it is missing). For an observed variable with latent parents, ``sig`` is
    the signature of those parents and ``offsets[k]`` the CPD row offset of its code ``k``.
    """

    cpd: CompiledCPD
    obs_parents: tuple[tuple[int, int, int], ...]
    lat_parents: tuple[tuple[int, int, int], ...]
    latent: bool
    sig: Signature | None
    offsets: np.ndarray | None


@dataclasses.dataclass(frozen=True)
class Plan:
    """The steps of a slice in topological order and the distinct signatures they use."""

    steps: tuple[Step, ...]
    sigs: tuple[Signature, ...]


def make_plan(
    slice_: CompiledSlice, latent_now: np.ndarray, latent_prev: np.ndarray | None,
    cards: Sequence[int],
) -> Plan:
    """The evaluation plan of a slice when the columns ``latent_now`` (bool ``(n_vars,)``) are
    latent at t and ``latent_prev`` at t-1."""
    steps = []
    sigs: dict[tuple, Signature] = {}
    for cpd in slice_.cpds:
        obs_p, lat_p = [], []
        for (col, lag), stride in zip(cpd.parents, cpd.strides):
            lat = latent_now[col] if lag == 0 else latent_prev[col]  # type: ignore[index]
            (lat_p if lat else obs_p).append((col, lag, stride))
        latent = bool(latent_now[cpd.col])
        sig = offsets = None
        if not latent and lat_p:
            sig = make_signature([(c, lag) for c, lag, _ in lat_p], cards)
            sigs.setdefault(sig.members, sig)
            stride_of = {(c, lag): s for c, lag, s in lat_p}
            digits = sig.digits()
            offsets = (digits * np.array([stride_of[m] for m in sig.members])).sum(axis=1)
        steps.append(Step(cpd, tuple(obs_p), tuple(lat_p), latent, sig, offsets))
    return Plan(tuple(steps), tuple(sigs.values()))


def _state_dtype(cards: Sequence[int]) -> type:
    m = max(cards)
    return np.int8 if m <= 127 else (np.int16 if m <= 32767 else np.int32)


def signature_codes(
    sig: Signature, new: np.ndarray, prev: np.ndarray | None, pos: np.ndarray
) -> np.ndarray:
    """int64 ``(P,)`` code of every particle's joint value of ``sig`` (``new``/``prev``: state
    arrays at t and t-1, ``pos[col]`` the state position of a model column)."""
    code = np.zeros(new.shape[0], dtype=np.int64)
    for (col, lag), mult in zip(sig.members, sig.mults):
        src = new if lag == 0 else prev
        code += src[:, pos[col]].astype(np.int64) * mult  # type: ignore[index]
    return code


class JointCoder:
    """Codes of the joint value of all the state (latent) columns, when there are few.

    ``code(state)`` is ``(P,)`` int64 in ``[0, size)``; a *pair code* ``now * size + prev``
    describes a particle's latent values at t and t-1. Signature codes are read off pair codes
    with a lookup (:meth:`sig_map`): one pass over the particles per step instead of one per
    signature.
    """

    MAX_SIZE = 64

    def __init__(self, state_cols: np.ndarray, cards: Sequence[int]) -> None:
        self.state_cols = np.asarray(state_cols, dtype=np.int64)
        self.cards = tuple(int(cards[c]) for c in self.state_cols)
        self.mults = np.array(_c_strides(self.cards), dtype=np.int64)
        self.size = int(np.prod(self.cards, dtype=np.int64)) if self.cards else 1
        self._pos = {int(c): q for q, c in enumerate(self.state_cols)}
        self._maps: dict[tuple, np.ndarray] = {}

    @classmethod
    def maybe(cls, state_cols: np.ndarray, cards: Sequence[int]) -> JointCoder | None:
        size = int(np.prod([cards[c] for c in state_cols], dtype=np.int64)) if len(state_cols) else 1
        return cls(state_cols, cards) if size <= cls.MAX_SIZE else None

    def code(self, state: np.ndarray) -> np.ndarray:
        out = np.zeros(state.shape[0], dtype=np.int64)
        for q, mult in enumerate(self.mults):
            out += state[:, q].astype(np.int64) * int(mult)
        return out

    def sig_map(self, sig: Signature) -> np.ndarray:
        """``(size * size,)`` the code of ``sig`` for every pair code."""
        out = self._maps.get(sig.members)
        if out is None:
            pair = np.arange(self.size * self.size)
            now, prev = pair // self.size, pair % self.size
            out = np.zeros(pair.size, dtype=np.int64)
            for (col, lag), mult in zip(sig.members, sig.mults):
                q = self._pos[col]
                j = now if lag == 0 else prev
                out += (j // self.mults[q]) % self.cards[q] * mult
            self._maps[sig.members] = out
        return out


_RUN_CACHE: dict[tuple[int, int], np.ndarray] = {}


def _run_index(r: int, n: int) -> np.ndarray:
    """``(r * n,)`` the run of every particle (cached: read only)."""
    key = (r, n)
    out = _RUN_CACHE.get(key)
    if out is None:
        if len(_RUN_CACHE) > 64:
            _RUN_CACHE.clear()
        out = np.repeat(np.arange(r), n)
        out.flags.writeable = False
        _RUN_CACHE[key] = out
    return out


def propagate(
    plan: Plan,
    prev: np.ndarray | None,
    obs: np.ndarray,
    obs_prev: np.ndarray | None,
    n: int,
    pos: np.ndarray,
    n_state: int,
    dtype: type,
    *,
    rng: np.random.Generator,
    coder: JointCoder | None = None,
    joint_prev: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Propagate and weight the particles of ``R`` runs by one slice.

    Parameters
    ----------
    plan
        From :func:`make_plan` for this slice and latent pattern.
    prev
        ``(R * N, n_state)`` particles at t-1 (run-major), or ``None`` for the initial slice.
    obs, obs_prev
        ``(R, n_vars)`` observed rows at t and t-1, ``-1`` = missing.
    n
        Particles per run.
    pos
        ``(n_vars,)`` position of each model column in the state arrays, ``-1`` if not stored.

    Returns
    -------
    new
        ``(R * N, n_state)`` particles at t.
    log_g
        ``(R * N,)`` log weight increments that vary between the particles of a run.
    log_c
        ``(R,)`` the increment shared by all the particles of a run.
    joint
        ``(R * N,)`` joint codes of ``new`` when a ``coder`` is given (``joint_prev``: those of
        ``prev``), else ``None``.
    """
    r = obs.shape[0]
    p = r * n
    run = _run_index(r, n)
    new = np.empty((p, n_state), dtype=dtype)
    log_g = np.zeros(p)
    log_c = np.zeros(r)
    tabs: dict[tuple, np.ndarray] = {}
    with np.errstate(divide="ignore", invalid="ignore"):
        for st in plan.steps:
            cpd = st.cpd
            base = np.zeros(r, dtype=np.int64)
            for col, lag, stride in st.obs_parents:
                src = obs if lag == 0 else obs_prev
                base += src[:, col] * stride  # type: ignore[index]
            q = pos[cpd.col]
            if not st.latent:
                y = obs[:, cpd.col]
                entry = base * cpd.card + y
                if st.sig is None:
                    log_c += cpd.flat_log[entry]
                else:
                    tab = cpd.flat_log[entry[:, None] + st.offsets[None, :] * cpd.card]
                    key = st.sig.members
                    tabs[key] = tabs[key] + tab if key in tabs else tab
                if q >= 0:
                    new[:, q] = np.repeat(y, n)
                continue
            cfg = base[run] if r > 1 else np.full(p, base[0])
            for col, lag, stride in st.lat_parents:
                src = new if lag == 0 else prev
                cfg = cfg + src[:, pos[col]].astype(np.int64) * stride  # type: ignore[index]
            u = rng.random(p)
            draw = np.zeros(p, dtype=np.int64)
            for cum in cpd.cum_cols:
                draw += cum[cfg] <= u
            y_runs = obs[:, cpd.col]
            if (y_runs >= 0).any():  # observed in some runs: clamp there
                y = y_runs[run]
                clamped = y >= 0
                val = np.where(clamped, y, draw)
                lp = cpd.flat_log[cfg * cpd.card + np.maximum(y, 0)]
                log_g += np.where(clamped, lp, 0.0)
            else:
                val = draw
            new[:, q] = val
        joint = coder.code(new) if coder is not None else None
        if coder is not None and plan.sigs:
            k2 = coder.size * coder.size
            pair = joint * coder.size + (joint_prev if prev is not None else 0)
            tab = np.zeros((r, k2))
            for sig in plan.sigs:
                tab += tabs[sig.members][:, coder.sig_map(sig)]
            log_g += tab.reshape(-1)[run * k2 + pair]
        else:
            for sig in plan.sigs:
                code = signature_codes(sig, new, prev, pos)
                log_g += tabs[sig.members].reshape(-1)[run * sig.size + code]
    return new, log_g, log_c, joint


# ============================================================================ batch engine
@dataclasses.dataclass
class StepView:
    """What the batch engine shows its hook after weighting at (run-relative) time ``t``.

    ``runs``: positions (0..R-1, into the data's runs) of the ``k`` runs still going, in the
    engine's order; ``rows``: their data row at t; ``new`` ``(k * N, n_state)`` the particles at
    t, ``prev`` those at t-1 they were propagated from (same particle index; ``None`` at t = 0);
    ``weights`` ``(k, N)`` normalised; ``ancestors`` is filled after resampling: ``(k * N,)`` the
    flat index in ``new`` of the particle each particle of the next step descends from.
    ``joint``/``joint_prev``: the joint latent codes of ``new``/``prev`` (when ``coder`` is set).
    """

    t: int
    runs: np.ndarray
    rows: np.ndarray
    obs: np.ndarray
    obs_prev: np.ndarray | None
    new: np.ndarray
    prev: np.ndarray | None
    weights: np.ndarray
    log_increment: np.ndarray
    resampled: np.ndarray
    ancestors: np.ndarray | None = None
    joint: np.ndarray | None = None
    joint_prev: np.ndarray | None = None
    coder: JointCoder | None = None


@dataclasses.dataclass
class FilterRun:
    """Summary of a batch run: the per-run log-likelihood estimates ``(R,)``, the ESS of every
    row ``(T,)`` (before resampling), the state layout and the latent mask used."""

    run_log_likelihood: np.ndarray
    ess: np.ndarray
    pos: np.ndarray
    state_cols: np.ndarray
    latent: np.ndarray


def _check_settings(n_particles: Any, ess_threshold: Any) -> tuple[int, float]:
    n = require_int(n_particles, "n_particles", minimum=1)
    thr = float(ess_threshold)
    if not 0.0 <= thr <= 1.0:
        raise ParameterError(f"ess_threshold must be in [0, 1], got {ess_threshold!r}")
    return n, thr


def run_filter(
    model: DBN,
    values: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    n_particles: int,
    *,
    rng: np.random.Generator,
    resampling: str | Callable = "systematic",
    ess_threshold: float = 0.5,
    hook: Callable[[StepView], None] | None = None,
    compiled: tuple[CompiledSlice, CompiledSlice] | None = None,
    progress: bool = False,
) -> FilterRun:
    """Filter every run of encoded data at once, calling ``hook`` at every time step.

    ``values`` int ``(T, n_vars)`` (``-1`` missing), ``starts``/``lengths`` ``(R,)``. Runs are
    processed longest first, so that the runs still going at step t are a prefix.
    """
    n, thr = _check_settings(n_particles, ess_threshold)
    require_generator(rng)
    scheme = rs.get_scheme(resampling)
    values = np.asarray(values, dtype=np.int64)
    starts = np.asarray(starts, dtype=np.int64)
    lengths = np.asarray(lengths, dtype=np.int64)
    cards = [model.cardinality(nm) for nm in model.names]
    init_slice, trans_slice = compiled if compiled is not None else compile_model(model)
    latent = (values < 0).any(axis=0)
    state_cols = np.flatnonzero(latent)
    pos = np.full(len(cards), -1, dtype=np.int64)
    pos[state_cols] = np.arange(state_cols.size)
    n_state = int(state_cols.size)
    dtype = _state_dtype(cards)
    coder = JointCoder.maybe(state_cols, cards)
    joint_state = None
    plan0 = make_plan(init_slice, latent, None, cards)
    plan1 = make_plan(trans_slice, latent, latent, cards)
    order = np.argsort(-lengths, kind="stable")
    sorted_len = lengths[order]
    t_max = int(sorted_len.max()) if sorted_len.size else 0
    loglik = np.zeros(len(lengths))
    ess_rows = np.zeros(values.shape[0])
    log_w = None
    state = None
    obs_prev = None
    steps = range(t_max)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="particle filter", leave=False)
    for t in steps:
        k = int(np.searchsorted(-sorted_len, -t, side="left"))  # runs with length > t
        runs = order[:k]
        rows = starts[runs] + t
        obs = values[rows]
        if t == 0:
            new, log_g, log_c, joint = propagate(plan0, None, obs, None, n, pos, n_state, dtype,
                                                 rng=rng, coder=coder)
            prev = joint_prev = None
            log_prior = np.full((k, n), -np.log(n))
        else:
            prev = state[: k * n]  # type: ignore[index]
            joint_prev = None if joint_state is None else joint_state[: k * n]
            obs_prev = obs_prev[:k]  # type: ignore[index]
            new, log_g, log_c, joint = propagate(plan1, prev, obs, obs_prev, n, pos, n_state,
                                                 dtype, rng=rng, coder=coder,
                                                 joint_prev=joint_prev)
            log_prior = log_w[:k]  # type: ignore[index]
        w, log_total = rs.normalise_log_weights(log_prior + log_g.reshape(k, n))
        inc = log_total + log_c
        loglik[runs] += inc
        e = rs.ess(w)
        ess_rows[rows] = e
        need = e < thr * n
        view = StepView(t, runs, rows, obs, obs_prev, new, prev, w, inc, need,
                        joint=joint, joint_prev=joint_prev, coder=coder)
        with np.errstate(invalid="ignore"):
            log_w = log_prior + log_g.reshape(k, n) - log_total[:, None]
        dead = ~np.isfinite(log_total)
        if dead.any():  # every particle impossible: uniform weights (log-likelihood -inf)
            log_w[dead] = -np.log(n)
        if need.all():
            anc = scheme(w, n, rng=rng)
            log_w[:] = -np.log(n)
        else:
            anc = np.broadcast_to(np.arange(n), (k, n)).copy()
            if need.any():
                anc[need] = scheme(w[need], n, rng=rng)
                log_w[need] = -np.log(n)
        flat_anc = (anc + (np.arange(k) * n)[:, None]).reshape(-1)
        view.ancestors = flat_anc
        if hook is not None:
            hook(view)
        state = new[flat_anc] if need.any() else new
        if joint is not None:
            joint_state = joint[flat_anc] if need.any() else joint
        obs_prev = obs
    return FilterRun(loglik, ess_rows, pos, state_cols, latent)


# ============================================================================ batch API
@dataclasses.dataclass
class ParticleFilterResult:
    """Output of :func:`particle_filter`.

    ``marginals``: ``{hidden name: (T, card)}`` filtering marginals, rows in the data's order;
    ``log_likelihood``: the estimate of log P(observed values), summed over runs;
    ``run_log_likelihood``: ``(R,)`` per run; ``ess``: ``(T,)`` effective sample size of each row
    after weighting.
    """

    marginals: dict[str, np.ndarray]
    log_likelihood: float
    run_log_likelihood: np.ndarray
    ess: np.ndarray


def _encode(model: DBN, data: Any, hidden_evidence: bool) -> Encoded:
    from dbnlab.model.data import encode

    return encode(model, data, hidden_evidence=hidden_evidence)


def particle_filter(
    model: DBN,
    data: Any,
    n_particles: int = 1000,
    *,
    rng: np.random.Generator,
    resampling: str | Callable = "systematic",
    ess_threshold: float = 0.5,
    hidden_evidence: bool = False,
    progress: bool = False,
) -> ParticleFilterResult:
    """Particle filtering of every run of ``data`` (a DataFrame or an ``Encoded``).

    ``n_particles`` per run; ``resampling`` one of ``multinomial``, ``stratified``,
    ``systematic``, ``residual``; resampling when the ESS falls below ``ess_threshold * N``.
    """
    require_generator(rng)
    enc = _encode(model, data, hidden_evidence)
    values = enc.values
    hidden_cols = [model.index(h) for h in model.hidden]
    out = {h: np.zeros((values.shape[0], model.cardinality(h))) for h in model.hidden}
    holder: dict[str, np.ndarray] = {}

    def hook(v: StepView) -> None:
        pos = holder["pos"]
        k, n = v.weights.shape
        run = np.repeat(np.arange(k), n)
        wflat = v.weights.reshape(-1)
        for h, col in zip(model.hidden, hidden_cols):
            card = out[h].shape[1]
            if pos[col] < 0:  # evidence in every row
                out[h][v.rows] = np.eye(card)[v.obs[:, col]]
                continue
            code = run * card + v.new[:, pos[col]].astype(np.int64)
            out[h][v.rows] = np.bincount(code, weights=wflat, minlength=k * card).reshape(k, card)

    latent = (values < 0).any(axis=0)
    pos = np.full(values.shape[1], -1, dtype=np.int64)
    pos[np.flatnonzero(latent)] = np.arange(int(latent.sum()))
    holder["pos"] = pos
    res = run_filter(model, values, enc.starts, enc.lengths, n_particles, rng=rng,
                     resampling=resampling, ess_threshold=ess_threshold, hook=hook,
                     progress=progress)
    return ParticleFilterResult(out, float(res.run_log_likelihood.sum()),
                                res.run_log_likelihood, res.ess)


def filter_marginals(
    model: DBN,
    data: Any,
    *,
    n_particles: int = 1000,
    rng: np.random.Generator,
    resampling: str | Callable = "systematic",
    ess_threshold: float = 0.5,
    hidden_evidence: bool = False,
) -> dict[str, np.ndarray]:
    """``{hidden name: (T, cardinality)}``: particle estimates of the filtering marginals (what
    ``model.filter(data)`` returns, by particles). A run where at some step every particle
    was impossible (the data has probability zero under the model, or far too few particles)
    is filtered on with uniform weights from there, and a :class:`RuntimeWarning` names it."""
    res = particle_filter(model, data, n_particles, rng=rng, resampling=resampling,
                          ess_threshold=ess_threshold, hidden_evidence=hidden_evidence)
    dead = np.flatnonzero(~np.isfinite(res.run_log_likelihood))
    if dead.size:
        import warnings

        runs = _encode(model, data, hidden_evidence).runs
        warnings.warn(
            f"particle filter: every particle was impossible at some step of {dead.size} run(s) "
            f"(first {runs[int(dead[0])]!r}); their marginals from there on rest on uniform weights. "
            "The data may have probability zero under the model (the exact filter says where), or "
            "the filter needs more particles.", RuntimeWarning, stacklevel=2)
    return res.marginals


# ============================================================================ online API
class ParticleFilter:
    """A step-by-step particle filter for one run (the decision layer's belief state).

    Parameters
    ----------
    model
        The DBN.
    n_particles
        Number of particles ``N``.
    rng
        Random generator (every draw of the filter comes from it).
    resampling
        ``multinomial``, ``stratified``, ``systematic`` (default) or ``residual``.
    ess_threshold
        Resample when the effective sample size falls below ``ess_threshold * N`` (1 = always).
    compiled
        :func:`compile_model` of ``model``, for callers that run many filters of one model
        (the decision layer: one per navigation); compiled here when ``None``.

    Observation rows (``start``/``step``) are a mapping ``{variable name: state name or index}``
    (absent, ``None`` or NaN = missing; a hidden variable given a value is clamped as evidence) or
    an int array ``(n_vars,)`` in ``model.names`` order with ``-1`` for missing.

    Attributes after ``start``: ``particles`` ``(N, n_vars)`` (after any resampling of this step),
    ``log_weights`` ``(N,)`` (normalised), ``weights``, ``marginals`` ``{hidden: (card,)}`` (from
    the weighted particles before resampling), ``log_likelihood`` (running estimate of
    log P(observations so far)), ``ess`` (before resampling), ``t`` (steps done, 1 after
    ``start``).
    """

    def __init__(
        self,
        model: DBN,
        n_particles: int,
        *,
        rng: np.random.Generator,
        resampling: str | Callable = "systematic",
        ess_threshold: float = 0.5,
        compiled: tuple[CompiledSlice, CompiledSlice] | None = None,
    ) -> None:
        self.model = model
        self.n_particles, self.ess_threshold = _check_settings(n_particles, ess_threshold)
        require_generator(rng)
        self.resampling = resampling
        self._scheme = rs.get_scheme(resampling)
        self.rng = rng
        # compile_model(model) of this very model, when the caller keeps one (read only)
        self._compiled = compiled if compiled is not None else compile_model(model)
        self._cards = [model.cardinality(nm) for nm in model.names]
        self._pos = np.arange(len(self._cards), dtype=np.int64)
        self._dtype = np.int64  # particles are handed out: no small-int overflow downstream
        self._plans: dict[tuple[bytes, bytes | None], Plan] = {}
        self._particles: np.ndarray | None = None
        self._log_w: np.ndarray | None = None
        self._obs_prev: np.ndarray | None = None
        self.marginals: dict[str, np.ndarray] = {}
        self.log_likelihood = 0.0
        self.ess = float(self.n_particles)
        self.t = 0

    # ---------------------------------------------------------------- observations
    def encode_row(self, obs: Mapping[str, Any] | np.ndarray | Sequence[int]) -> np.ndarray:
        """An observation row as int64 ``(n_vars,)`` with ``-1`` for missing."""
        model = self.model
        nv = len(model.names)
        if isinstance(obs, Mapping):
            row = np.full(nv, -1, dtype=np.int64)
            for name, value in obs.items():
                j = model.index(name) if name in model.names else None
                if j is None:
                    raise DataError(f"observation has unknown variable {name!r}; the model has "
                                    f"{list(model.names)}")
                if value is None or (isinstance(value, float) and np.isnan(value)):
                    continue
                try:
                    import pandas as pd

                    if value is pd.NA:
                        continue
                except ImportError:  # pragma: no cover
                    pass
                states = model.states(name)
                if isinstance(value, str):
                    if value not in states:
                        raise DataError(f"observation of {name!r} is {value!r}, not one of its "
                                        f"states {list(states)}")
                    row[j] = states.index(value)
                elif isinstance(value, (int, np.integer)) and not isinstance(value, bool):
                    if not 0 <= int(value) < len(states):
                        raise DataError(f"observation of {name!r} has state index {int(value)}, "
                                        f"outside 0..{len(states) - 1}")
                    row[j] = int(value)
                else:
                    raise DataError(f"observation of {name!r} has value {value!r} of type "
                                    f"{type(value).__name__}; give a state name or index")
            return row
        row = np.asarray(obs)
        if row.shape != (nv,) or not np.issubdtype(row.dtype, np.integer):
            raise DataError(f"an observation row must be a mapping or an int array of shape "
                            f"({nv},) in model.names order, got {row.dtype} {row.shape}")
        row = row.astype(np.int64)
        bad = np.flatnonzero((row < -1) | (row >= np.array(self._cards)))
        if bad.size:
            j = int(bad[0])
            raise DataError(f"observation of {model.names[j]!r} has state index {int(row[j])}, "
                            f"outside 0..{self._cards[j] - 1}")
        return row

    def _plan(self, which: int, latent_now: np.ndarray, latent_prev: np.ndarray | None) -> Plan:
        key = (which, latent_now.tobytes(), None if latent_prev is None else latent_prev.tobytes())
        plan = self._plans.get(key)  # type: ignore[call-overload]
        if plan is None:
            plan = make_plan(self._compiled[which], latent_now, latent_prev, self._cards)
            self._plans[key] = plan  # type: ignore[index]
        return plan

    # ---------------------------------------------------------------- filtering
    def start(self, obs: Mapping[str, Any] | np.ndarray | Sequence[int]) -> ParticleFilter:
        """Draw the particles of the initial slice given the first observation row."""
        row = self.encode_row(obs)
        plan = self._plan(0, row < 0, None)
        new, log_g, log_c, _ = propagate(plan, None, row[None, :], None, self.n_particles,
                                      self._pos, len(self._cards), self._dtype, rng=self.rng)
        self.log_likelihood = 0.0
        self.t = 0
        self._finish(new, log_g, log_c, row, initial=True)
        return self

    def step(self, obs: Mapping[str, Any] | np.ndarray | Sequence[int]) -> ParticleFilter:
        """Propagate by one transition slice, weight with ``obs``, resample if the ESS is low."""
        if self._particles is None:
            raise ParameterError("call start(first_row) before step(row)")
        row = self.encode_row(obs)
        plan = self._plan(1, row < 0, self._obs_prev < 0)  # type: ignore[operator]
        new, log_g, log_c, _ = propagate(plan, self._particles, row[None, :],
                                      self._obs_prev[None, :],  # type: ignore[index]
                                      self.n_particles, self._pos, len(self._cards),
                                      self._dtype, rng=self.rng)
        self._finish(new, log_g, log_c, row, initial=False)
        return self

    def _finish(self, new: np.ndarray, log_g: np.ndarray, log_c: np.ndarray, row: np.ndarray,
                *, initial: bool) -> None:
        n = self.n_particles
        prior = np.full(n, -np.log(n)) if initial else self._log_w
        w, log_total = rs.normalise_log_weights(prior + log_g)
        self.log_likelihood += float(log_total + log_c[0])
        self.marginals = {
            h: np.bincount(new[:, self.model.index(h)].astype(np.int64), weights=w,
                           minlength=self.model.cardinality(h))
            for h in self.model.hidden
        }
        self.ess = float(rs.ess(w))
        if np.isfinite(log_total):
            log_w = prior + log_g - log_total
        else:  # every particle impossible: uniform weights (log-likelihood -inf)
            log_w = np.full(n, -np.log(n))
        if self.ess < self.ess_threshold * n:
            anc = self._scheme(w, n, rng=self.rng)
            new = new[anc]
            log_w = np.full(n, -np.log(n))
        self._particles = new
        self._log_w = log_w
        self._obs_prev = row
        self.t += 1

    # ---------------------------------------------------------------- state
    @property
    def particles(self) -> np.ndarray:
        """``(N, n_vars)`` int64, the current particles (``model.names`` order)."""
        if self._particles is None:
            raise ParameterError("the filter has not started; call start(first_row)")
        return self._particles

    @property
    def log_weights(self) -> np.ndarray:
        """``(N,)`` normalised log-weights of :attr:`particles`."""
        if self._log_w is None:
            raise ParameterError("the filter has not started; call start(first_row)")
        return self._log_w

    @property
    def weights(self) -> np.ndarray:
        """``(N,)`` normalised weights of :attr:`particles`."""
        return np.exp(self.log_weights)

    def sample(self, m: int, *, rng: np.random.Generator) -> np.ndarray:
        """``(m, n_vars)`` a resampled copy of the particles (equal weights), for projection."""
        anc = self._scheme(self.weights, require_int(m, "m", minimum=1), rng=require_generator(rng))
        return self.particles[anc].astype(np.int64)

    def copy(self) -> ParticleFilter:
        """An independent copy sharing the model and the generator."""
        new = object.__new__(ParticleFilter)
        new.__dict__.update(self.__dict__)
        for attr in ("_particles", "_log_w", "_obs_prev"):
            val = getattr(self, attr)
            setattr(new, attr, None if val is None else val.copy())
        new.marginals = {k: v.copy() for k, v in self.marginals.items()}
        return new
