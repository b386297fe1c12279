"""EM with a particle filter: the paper's Algorithms 2 and 3 (§3.2), and a particle smoother.

Two E-steps share the batch particle filter of :mod:`dbnlab.inference.particle` and the same
M-step (eq. 8: expected counts plus Dirichlet pseudo-counts, normalised over each CPD's last axis;
parameters tied over time; the initial slice learned from the first row of every run).

``algorithm="smoother"`` (the default of ``model.fit(method="particle")``)
    Particle-smoothed expected counts. The forward filter runs over all variables; the weighted
    particle *trajectories* of each run (genealogy tracing: every particle's line of ancestors)
    give, for every time step t and every CPD, a weighted sample of the parents' and the child's
    values at t-1 and t under P(hidden | all the run's observations). With ``lag=L`` (default
    10) the counts of step t use the lineage traced back from step ``t + L`` (fixed-lag
    smoothing: P(hidden_t | observations up to t + L)); ``lag=None`` traces from each run's last
    step. This is the sound variant: with ``lag=None`` the counts converge to exact EM's
    expected counts as N grows, but the genealogy degenerates over long runs (few distinct
    ancestors survive far back); a fixed lag trades a small bias for much less variance. On the
    paper-scale benchmark DBN (``benchmarks/em.py``) with 1000 particles, the relative L1 error
    of the counts of ``hidden_state``'s CPD (8640 parent configurations) against the exact ones
    was 0.37 (full genealogy), 0.17 (lag 5), 0.22 (lag 10), 0.27 (lag 20) on 120 runs of ~58
    steps, and 0.60 / 0.20 / 0.26 / 0.32 on 2 runs of 1000 steps (``hidden_env``: 0.034 /
    0.012 / 0.018 / 0.022).

``algorithm="paper"``
    Algorithm 2 with the scaling patch of Algorithm 3, as written. Per variable X^i and time t:

    - B(π_t^i) (eq. 4): the particle filter's joint of X^i's parents given Y_{1:t}, by
      marginalising the weighted particles after weighting at t (parents at t-1 taken from the
      particle each one was propagated from) and normalising;
    - α(π_t^i) = [∏_{X^k ∈ π^i} α(X^k)] B(π_t^i) (eq. 5), α(X^i_t) = Σ_π α(π) γ(X^i|π) φ^i(Y_t)
      (eq. 2), then α(X^i_t) /= scale_{i,t} = Σ_x α(X^i_t = x) (Algorithm 3, lines 1–2);
    - φ^i(Y_t) is read as the evidence that Y_t puts on X^i itself: 1[x = y^i_t] for an observed
      variable, 1 for a hidden (or missing) one — what the observations say about hidden
      variables enters through B, which conditions on Y_{1:t};
    - equation 6 (the backward message) is read as

          β(X^i_t = x) = φ^i(x) / scale_{i,t} · Σ_{(X^k, lag) ∈ Ch(X^i)}  Σ_{x^k ∈ D^k}
                          β(X^k_{t+lag} = x^k) · mean_{π̃^k ∋ x} γ(x^k | π̃^k) / |D^k|

      i.e. the sum runs over every child edge of X^i in the transition slice (a child in the
      same slice, lag 0, uses β at t; a child in the next slice, lag 1, uses β at t+1 and exists
      only before the run's last step), ``mean_{π̃ ∋ x}`` is the paper's ``Σ_π̃ / C_π`` (an
      unweighted average of the child's CPD over the configurations of its *other* parents), the
      paper's φ^i(Y_t) is a factor of X^i's own evidence, and the division by scale_{i,t} is
      Algorithm 3 line 3. A variable without children in the run (or at a run's last step
      with children only in the next slice) has β = φ^i / scale_{i,t} (the HMM base case
      β_T = 1). The scaling of Algorithm 3 does not keep β in range (each step divides by
      scale_{i,t} but the average over |D^k| shrinks it): a β vector whose maximum leaves
      [1e-200, 1e200] is renormalised to max 1 — the one departure from the text (on the
      benchmark data, runs up to 310 steps, 15 of 147,000 β vectors needed it);
    - eq. 7: the expected count of (π, x) at t is α(π_t^i) γ(x|π) φ^i(x) β(X^i_t = x), normalised
      to sum to one per run and time step (the division by φ(Y_{1:T}|λ) of the text, which the
      scaling turns into this per-step normalisation); eq. 8 sums them over t.

    This reading keeps every term of the text but it is not an EM: B already conditions on the
    observations that α multiplies in again, and eq. 6 averages over the other parents instead
    of weighting them by their posterior, so the counts are not expectations under any posterior
    and the likelihood need not rise. It is kept to measure the text as written.

The log-likelihood recorded each iteration is the particle filter's estimate for the CPDs of that
E-step (noisy). Because of the noise the convergence test is relative and patient: stop when the
estimate has not beaten its best by ``tol * |log L|`` for ``patience`` iterations in a row.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from dbnlab.checks import require_int
from dbnlab.errors import ParameterError
from dbnlab.inference.particle import (
    CompiledCPD,
    CompiledSlice,
    JointCoder,
    Signature,
    StepView,
    _run_index,
    compile_model,
    make_signature,
    run_filter,
)
from dbnlab.learning.pooled import confidence_counts, maximise_pooled
from dbnlab.model.data import add_counts

if TYPE_CHECKING:
    from dbnlab.model.dbn import DBN

__all__ = ["ParticleEM", "expected_counts", "fit_particle_em"]

ALGORITHMS = ("smoother", "paper")


# ============================================================================ counting plans
@dataclasses.dataclass(frozen=True)
class _CountPlan:
    """How the entries of one CPD are counted from per-run data and latent signature codes.

    Entry index of (parents, value) = ``sum(obs values * obs strides) + offsets[code]``.
    ``par_sig``/``par_offsets``: the same over the latent *parents* only (rows, for the paper)."""

    cpd: CompiledCPD
    obs: tuple[tuple[int, int, int], ...]  # (column, lag, entry stride), the child included
    sig: Signature | None
    offsets: np.ndarray  # (K,) entry offsets of the codes of sig
    par_obs: tuple[tuple[int, int, int], ...]  # (column, lag, row stride) observed parents
    par_sig: Signature | None
    par_offsets: np.ndarray  # (K',) row offsets of the codes of par_sig
    par_members: tuple[tuple[int, int, int], ...]  # (column, lag, digit position) latent parents


def _count_plans(slice_: CompiledSlice, latent: np.ndarray, cards: list[int]) -> list[_CountPlan]:
    plans = []
    for cpd in slice_.cpds:
        obs, lat = [], []
        par_obs, par_lat = [], []
        for (col, lag), stride in zip(cpd.parents, cpd.strides):
            if latent[col]:
                lat.append((col, lag, stride * cpd.card))
                par_lat.append((col, lag, stride))
            else:
                obs.append((col, lag, stride * cpd.card))
                par_obs.append((col, lag, stride))
        if latent[cpd.col]:
            lat.append((cpd.col, 0, 1))
        else:
            obs.append((cpd.col, 0, 1))
        sig, offsets = _sig_offsets(lat, cards)
        par_sig, par_offsets = _sig_offsets(par_lat, cards)
        members = ()
        if par_sig is not None:
            members = tuple((c, lag, par_sig.members.index((c, lag))) for c, lag, _ in par_lat)
        plans.append(_CountPlan(cpd, tuple(obs), sig, offsets, tuple(par_obs), par_sig,
                                par_offsets, members))
    return plans


def _sig_offsets(members: list[tuple[int, int, int]], cards: list[int]):
    if not members:
        return None, np.zeros(1, dtype=np.int64)
    sig = make_signature([(c, lag) for c, lag, _ in members], cards)
    stride_of = {(c, lag): s for c, lag, s in members}
    offsets = (sig.digits() * np.array([stride_of[m] for m in sig.members])).sum(axis=1)
    return sig, offsets.astype(np.int64)


def _base(members: tuple[tuple[int, int, int], ...], obs: np.ndarray, obs_prev: np.ndarray | None,
          k: int) -> np.ndarray:
    base = np.zeros(k, dtype=np.int64)
    for col, lag, stride in members:
        src = obs if lag == 0 else obs_prev
        base += src[:k, col] * stride  # type: ignore[index]
    return base


def _codes(sig: Signature, now: np.ndarray, prev: np.ndarray | None, pos: np.ndarray) -> np.ndarray:
    code = np.zeros(now.shape[0], dtype=np.int64)
    for (col, lag), mult in zip(sig.members, sig.mults):
        src = now if lag == 0 else prev
        code += src[:, pos[col]].astype(np.int64) * mult  # type: ignore[index]
    return code


def _histograms(sigs: dict[tuple, Signature], now: np.ndarray, prev: np.ndarray | None,
                pos: np.ndarray, w: np.ndarray, coder: JointCoder | None = None,
                joint: np.ndarray | None = None,
                joint_prev: np.ndarray | None = None) -> dict[tuple, np.ndarray]:
    """``{members: (k, K)}`` weighted histogram of every signature's codes per run.

    With a ``coder`` (and the joint codes of ``now``/``prev``), one histogram of pair codes is
    taken per run and summed into every signature's codes."""
    k, n = w.shape
    run = _run_index(k, n)
    wflat = w.reshape(-1)
    out = {}
    if coder is not None and sigs:
        k2 = coder.size * coder.size
        pair = joint * coder.size + (joint_prev if joint_prev is not None else 0)  # type: ignore[operator]
        hist = np.bincount(run * k2 + pair, weights=wflat, minlength=k * k2).reshape(k, k2)
        rows = np.arange(k)[:, None]
        for key, sig in sigs.items():
            idx = (rows * sig.size + coder.sig_map(sig)[None, :]).ravel()
            out[key] = np.bincount(idx, weights=hist.ravel(),
                                   minlength=k * sig.size).reshape(k, sig.size)
        return out
    for key, sig in sigs.items():
        code = run * sig.size + _codes(sig, now, prev, pos)
        out[key] = np.bincount(code, weights=wflat, minlength=k * sig.size).reshape(k, sig.size)
    return out


# ============================================================================ the smoother E-step
@dataclasses.dataclass
class _Store:
    new: list = dataclasses.field(default_factory=list)
    anc: list = dataclasses.field(default_factory=list)
    w: list = dataclasses.field(default_factory=list)
    obs: list = dataclasses.field(default_factory=list)
    k: list = dataclasses.field(default_factory=list)
    coder: JointCoder | None = None

    def hook(self, v: StepView) -> None:
        self.coder = v.coder
        # with a coder only the joint codes are kept (the particles are read off them)
        self.new.append(v.joint if v.coder is not None else v.new)
        self.anc.append(v.ancestors)
        self.w.append(v.weights)
        self.obs.append(v.obs)
        self.k.append(v.weights.shape[0])


def _accumulate(plans: list[_CountPlan], counts: dict[int, np.ndarray],
                hists: dict[tuple, np.ndarray], obs: np.ndarray, obs_prev: np.ndarray | None,
                k: int) -> None:
    for pl in plans:
        base = _base(pl.obs, obs, obs_prev, k)
        if pl.sig is None:
            add_counts(counts[pl.cpd.col], base)
            continue
        h = hists[pl.sig.members]
        idx = base[:, None] + pl.offsets[None, :]
        add_counts(counts[pl.cpd.col], idx.ravel(), h.ravel())


def _smoother_counts(store: _Store, n: int, pos: np.ndarray, plans0: list[_CountPlan],
                     plans1: list[_CountPlan], counts0: dict, counts1: dict,
                     lag: int | None) -> None:
    t_max = len(store.k)
    sigs0 = {pl.sig.members: pl.sig for pl in plans0 if pl.sig is not None}
    sigs1 = {pl.sig.members: pl.sig for pl in plans1 if pl.sig is not None}

    coder = store.coder

    def count_at(s: int, idx: np.ndarray, w: np.ndarray) -> None:
        k = store.k[s]
        now = store.new[s][idx]
        prev = store.new[s - 1][store.anc[s - 1][idx]] if s else None
        if coder is not None:  # now/prev are joint codes
            sigs = sigs0 if s == 0 else sigs1
            hists = _histograms(sigs, None, None, pos, w, coder, now, prev)  # type: ignore[arg-type]
        else:
            hists = _histograms(sigs0 if s == 0 else sigs1, now, prev, pos, w)
        if s == 0:
            _accumulate(plans0, counts0, hists, store.obs[0], None, k)
        else:
            _accumulate(plans1, counts1, hists, store.obs[s], store.obs[s - 1], k)

    def trace(top: int, bottom: int, visit: Callable[[int, np.ndarray, np.ndarray], None] | None):
        idx = np.zeros(0, dtype=np.int64)
        w = np.zeros((0, n))
        for t in range(top, bottom - 1, -1):
            if idx.size:
                idx = store.anc[t][idx]
            done = idx.size // n
            k = store.k[t]
            if k > done:
                idx = np.concatenate([idx, np.arange(done * n, k * n)])
                w = np.concatenate([w, store.w[t][done:k]])
            if visit is not None:
                visit(t, idx, w)
        return idx, w

    if lag is None:
        trace(t_max - 1, 0, count_at)
        return
    for s in range(t_max):
        idx, w = trace(min(s + lag, t_max - 1), s, None)
        count_at(s, idx, w)


# ============================================================================ the paper's E-step
def _mean_tensors(slice_: CompiledSlice, model: DBN) -> dict[tuple[int, int], np.ndarray]:
    """``{(child col, parent position): (card_parent, card_child)}`` the child's CPD averaged
    over its other parents (eq. 6's ``Σ_π̃ / C_π``)."""
    out = {}
    for cpd in slice_.cpds:
        full = cpd.table.reshape(cpd.parent_cards + (cpd.card,))
        npar = len(cpd.parents)
        for j in range(npar):
            axes = tuple(a for a in range(npar) if a != j)
            out[(cpd.col, j)] = full.mean(axis=axes) if axes else full
    return out


def _guard(v: np.ndarray) -> np.ndarray:
    m = v.max(axis=1, keepdims=True)
    bad = (m > 1e200) | ((m < 1e-200) & (m > 0))
    if bad.any():
        v = np.where(bad, v / np.where(bad, m, 1.0), v)
    return v


def _paper_counts(model: DBN, store: _PaperStore, n: int, plans0: list[_CountPlan],
                  plans1: list[_CountPlan], slices: tuple[CompiledSlice, CompiledSlice],
                  counts0: dict, counts1: dict) -> None:
    cards = [model.cardinality(nm) for nm in model.names]
    t_max = len(store.k)
    nv = len(cards)
    means = (_mean_tensors(slices[0], model), _mean_tensors(slices[1], model))
    # child edges of every column: (child col, parent position, lag) per slice
    edges: list[list[list[tuple[int, int, int]]]] = [[[] for _ in range(nv)] for _ in range(2)]
    for which, sl in enumerate(slices):
        for cpd in sl.cpds:
            for j, (col, lag) in enumerate(cpd.parents):
                edges[which][col].append((cpd.col, j, lag))
    alpha: list[dict[int, np.ndarray]] = []
    scale: list[dict[int, np.ndarray]] = []
    a_pi: list[dict[int, np.ndarray]] = []
    phi_all: list[dict[int, np.ndarray]] = []
    # ------------------------------------------------------------------ forward (eq. 5, 2, Alg 3)
    for t in range(t_max):
        k = store.k[t]
        obs = store.obs[t]
        obs_prev = store.obs[t - 1] if t else None
        plans = plans0 if t == 0 else plans1
        al: dict[int, np.ndarray] = {}
        sc: dict[int, np.ndarray] = {}
        ap: dict[int, np.ndarray] = {}
        ph: dict[int, np.ndarray] = {}
        for pl in plans:
            cpd = pl.cpd
            if pl.par_sig is None:
                a = np.ones((k, 1))
            else:
                a = store.b[t][pl.par_sig.members].copy()  # B(π_t) (k, K)
                digits = pl.par_sig.digits()
                for col, lag, d in pl.par_members:
                    src = al if lag == 0 else alpha[t - 1]
                    a *= src[col][:k][:, digits[:, d]]
            for col, lag, _ in pl.par_obs:
                src = al if lag == 0 else alpha[t - 1]
                yv = (obs if lag == 0 else obs_prev)[:k, col]  # type: ignore[index]
                a *= src[col][:k][np.arange(k), yv][:, None]
            base = _base(pl.par_obs, obs, obs_prev, k)
            rows = cpd.table[base[:, None] + pl.par_offsets[None, :]]  # (k, K, card)
            y = obs[:k, cpd.col]
            phi = np.where((y >= 0)[:, None], np.eye(cpd.card)[np.maximum(y, 0)], 1.0)
            al_i = np.einsum("kc,kcx->kx", a, rows) * phi
            s = al_i.sum(axis=1)
            good = s > 0
            al_i = np.where(good[:, None], al_i / np.where(good, s, 1.0)[:, None],
                            phi / phi.sum(axis=1, keepdims=True))
            al[cpd.col] = al_i
            sc[cpd.col] = np.where(good, s, 1.0)
            ap[cpd.col] = a
            ph[cpd.col] = phi
        alpha.append(al)
        scale.append(sc)
        a_pi.append(ap)
        phi_all.append(ph)
    # ------------------------------------------------------------------ backward (eq. 6, 7)
    beta_next: dict[int, np.ndarray] = {}
    for t in range(t_max - 1, -1, -1):
        k = store.k[t]
        k_next = store.k[t + 1] if t + 1 < t_max else 0
        obs = store.obs[t]
        obs_prev = store.obs[t - 1] if t else None
        which = 0 if t == 0 else 1
        plans = plans0 if t == 0 else plans1
        beta: dict[int, np.ndarray] = {}
        for pl in reversed(plans):
            cpd = pl.cpd
            col = cpd.col
            total = np.zeros((k, cpd.card))
            has = np.zeros(k, dtype=bool)
            for child, j, lag in edges[which][col]:
                if lag == 0:
                    m = means[which][(child, j)]
                    total += beta[child] @ m.T / m.shape[1]
                    has[:] = True
            if k_next:
                for child, j, lag in edges[1][col]:
                    if lag == 1:
                        m = means[1][(child, j)]
                        total[:k_next] += beta_next[child][:k_next] @ m.T / m.shape[1]
                        has[:k_next] = True
            total = np.where(has[:, None], total, 1.0)
            b = _guard(phi_all[t][col] * total / scale[t][col][:, None])
            beta[col] = b
            # eq. 7: expected counts of (π, x) at t, normalised per run
            base = _base(pl.par_obs, obs, obs_prev, k)
            rows = cpd.table[base[:, None] + pl.par_offsets[None, :]]
            xi = a_pi[t][col][:, :, None] * rows * b[:, None, :]
            z = xi.sum(axis=(1, 2))
            ok = z > 0
            xi = xi[ok] / z[ok][:, None, None]
            entry = (base[ok][:, None] + pl.par_offsets[None, :]) * cpd.card
            idx = entry[:, :, None] + np.arange(cpd.card)[None, None, :]
            target = counts0 if t == 0 else counts1
            add_counts(target[col], idx.ravel(), xi.ravel())
        beta_next = beta


@dataclasses.dataclass
class _PaperStore:
    plans0: list
    plans1: list
    pos: np.ndarray
    b: list = dataclasses.field(default_factory=list)
    obs: list = dataclasses.field(default_factory=list)
    k: list = dataclasses.field(default_factory=list)

    def hook(self, v: StepView) -> None:
        plans = self.plans0 if v.t == 0 else self.plans1
        sigs = {pl.par_sig.members: pl.par_sig for pl in plans if pl.par_sig is not None}
        self.b.append(_histograms(sigs, v.new, v.prev, self.pos, v.weights, v.coder, v.joint,
                                  v.joint_prev))
        self.obs.append(v.obs)
        self.k.append(v.weights.shape[0])


# ============================================================================ E-step entry
def expected_counts(
    model: DBN,
    values: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    *,
    n_particles: int,
    rng: np.random.Generator,
    algorithm: str = "smoother",
    lag: int | None = 10,
    resampling: str | Callable = "systematic",
    ess_threshold: float = 0.5,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], float]:
    """One E-step on encoded data (``values`` ``(T, n_vars)`` with ``-1`` = missing).

    Returns the expected counts of every transition CPD and every initial CPD (arrays shaped like
    the CPDs) and the particle estimate of the log-likelihood under ``model``.
    """
    if algorithm not in ALGORITHMS:
        raise ParameterError(f"algorithm must be one of {list(ALGORITHMS)}, got {algorithm!r}")
    if lag is not None and (isinstance(lag, bool) or int(lag) != lag or lag < 0):
        raise ParameterError(f"lag must be None or a non-negative integer, got {lag!r}")
    values = np.asarray(values, dtype=np.int64)
    cards = [model.cardinality(nm) for nm in model.names]
    slices = compile_model(model)
    latent = (values < 0).any(axis=0)
    pos = np.full(len(cards), -1, dtype=np.int64)
    pos[np.flatnonzero(latent)] = np.arange(int(latent.sum()))
    plans0 = _count_plans(slices[0], latent, cards)
    plans1 = _count_plans(slices[1], latent, cards)
    counts0 = {pl.cpd.col: np.zeros(pl.cpd.table.size) for pl in plans0}
    counts1 = {pl.cpd.col: np.zeros(pl.cpd.table.size) for pl in plans1}
    n = require_int(n_particles, "n_particles", minimum=1)
    if algorithm == "smoother":
        store = _Store()
        res = run_filter(model, values, starts, lengths, n, rng=rng, resampling=resampling,
                         ess_threshold=ess_threshold, hook=store.hook, compiled=slices)
        _smoother_counts(store, n, pos, plans0, plans1, counts0, counts1,
                         None if lag is None else int(lag))
    else:
        pstore = _PaperStore(plans0, plans1, pos)
        res = run_filter(model, values, starts, lengths, n, rng=rng, resampling=resampling,
                         ess_threshold=ess_threshold, hook=pstore.hook, compiled=slices)
        _paper_counts(model, pstore, n, plans0, plans1, slices, counts0, counts1)
    names = model.names
    trans = {names[c]: a.reshape(model.transition[names[c]].shape) for c, a in counts1.items()}
    init = {names[c]: a.reshape(model.initial[names[c]].shape) for c, a in counts0.items()}
    return trans, init, float(res.run_log_likelihood.sum())


def m_step(model: DBN, trans: dict[str, np.ndarray], init: dict[str, np.ndarray],
           pseudo_count: float) -> None:
    """Eq. 8 with Dirichlet pseudo-counts: ``cpd ∝ counts + pseudo_count`` over the last axis.

    Structural zeros (entries exactly 0 in the current CPD) stay zero. A parent configuration
    with no count and no pseudo-count keeps its current row. Pooled CPDs are fitted as in
    :mod:`dbnlab.learning.pooled`."""
    new_t, new_i = {}, {}
    for counts, table, out in ((trans, model.transition, new_t), (init, model.initial, new_i)):
        for name, c in counts.items():
            cur = table[name]
            prior = np.where(cur > 0, pseudo_count, 0.0)
            num = np.where(cur > 0, c, 0.0) + prior
            z = num.sum(axis=-1, keepdims=True)
            out[name] = np.where(z > 0, num / np.where(z > 0, z, 1.0), cur)
    maximise_pooled(model, trans, new_t, None, pseudo_count)
    model.set_cpds(transition=new_t, initial=new_i)


# ============================================================================ estimator
class ParticleEM:
    """Particle EM (see the module docstring); scikit-learn manners.

    Parameters
    ----------
    n_particles
        Particles per run.
    max_iter
        Maximum number of EM iterations.
    tol, patience
        Convergence: stop when the log-likelihood estimate has not risen above its best by more
        than ``tol * |log L|`` for ``patience`` iterations in a row (the estimate is noisy; with
        ``patience=1`` this is the paper's "while φ(Y|λ) increases").
    pseudo_count
        Dirichlet pseudo-count added to every non-structural-zero CPD entry.
    algorithm
        ``"smoother"`` (default; particle-smoothed expected counts) or ``"paper"``
        (Algorithms 2 + 3 as written).
    lag
        Fixed lag of the smoother (default 10; ``None``: trace from each run's last step).
    resampling, ess_threshold
        As in :class:`dbnlab.inference.particle.ParticleFilter`.
    init
        ``"random"``: start from CPDs drawn from ``rng``; ``"model"``: from the model's CPDs.
    rng
        Random generator (required by :meth:`fit`).
    progress
        A tqdm progress bar over iterations.

    Learned attributes (also set on the model): ``log_likelihood_history_`` (one estimate per
    E-step, for the CPDs of that E-step; the last is for the returned CPDs), ``n_iter_``
    (M-steps done), ``converged_``, ``confidence_counts_`` / ``initial_confidence_counts_``
    (particle-smoothed expected counts under the returned CPDs, without pseudo-counts: §4.3),
    ``iteration_seconds_`` (wall seconds of each E-step + M-step) and ``model_``.
    """

    def __init__(
        self,
        *,
        n_particles: int = 1000,
        max_iter: int = 100,
        tol: float = 1e-4,
        pseudo_count: float = 1.0,
        algorithm: str = "smoother",
        lag: int | None = 10,
        resampling: str | Callable = "systematic",
        ess_threshold: float = 0.5,
        init: str = "random",
        patience: int = 3,
        rng: np.random.Generator | None = None,
        progress: bool = False,
    ) -> None:
        self.n_particles = require_int(n_particles, "n_particles", minimum=1)
        self.max_iter = max_iter
        self.tol = tol
        self.pseudo_count = pseudo_count
        self.algorithm = algorithm
        self.lag = lag
        self.resampling = resampling
        self.ess_threshold = ess_threshold
        self.init = init
        self.patience = patience
        self.rng = rng
        self.progress = progress

    def _check(self) -> None:
        if not isinstance(self.rng, np.random.Generator):
            raise ParameterError("particle EM needs rng=np.random.Generator (e.g. "
                                 "np.random.default_rng(seed))")
        if isinstance(self.max_iter, bool) or int(self.max_iter) != self.max_iter \
                or self.max_iter < 1:
            raise ParameterError(f"max_iter must be a positive integer, got {self.max_iter!r}")
        if not np.isfinite(self.tol) or self.tol < 0:
            raise ParameterError(f"tol must be >= 0, got {self.tol!r}")
        if not np.isfinite(self.pseudo_count) or self.pseudo_count < 0:
            raise ParameterError(f"pseudo_count must be >= 0, got {self.pseudo_count!r}")
        if isinstance(self.patience, bool) or int(self.patience) != self.patience \
                or self.patience < 1:
            raise ParameterError(f"patience must be a positive integer, got {self.patience!r}")
        if self.init not in ("random", "model"):
            raise ParameterError(f"init must be 'random' or 'model', got {self.init!r}")
        if self.algorithm not in ALGORITHMS:
            raise ParameterError(f"algorithm must be one of {list(ALGORITHMS)}, "
                                 f"got {self.algorithm!r}")

    def fit(self, model: DBN, data: Any, *, hidden_evidence: bool = False) -> ParticleEM:
        """Learn ``model``'s CPDs from ``data`` (DataFrame or ``Encoded``) in place; returns
        ``self``."""
        from dbnlab.model.data import encode

        self._check()
        enc = encode(model, data, hidden_evidence=hidden_evidence, min_length=1)
        rng = self.rng
        if self.init == "random":
            model.randomize(rng=rng)  # type: ignore[arg-type]
        history: list[float] = []
        seconds: list[float] = []
        converged = False
        best, stale = -np.inf, 0
        trans = init = None
        iterations = range(int(self.max_iter))
        if self.progress:
            from tqdm.auto import tqdm

            iterations = tqdm(iterations, desc="particle EM", leave=False)
        for _ in iterations:
            t0 = time.perf_counter()
            trans, init, ll = expected_counts(
                model, enc.values, enc.starts, enc.lengths, n_particles=self.n_particles,
                rng=rng, algorithm=self.algorithm, lag=self.lag,  # type: ignore[arg-type]
                resampling=self.resampling, ess_threshold=self.ess_threshold,
            )
            history.append(ll)
            if np.isfinite(ll) and ll > best + self.tol * abs(ll):
                best, stale = ll, 0
            else:
                stale += 1
            if stale >= self.patience:
                converged = True
                seconds.append(time.perf_counter() - t0)
                break
            m_step(model, trans, init, float(self.pseudo_count))
            seconds.append(time.perf_counter() - t0)
        n_m_steps = len(history) - 1 if converged else len(history)
        if not converged:
            # one more E-step: the confidence counts (and the last history entry) are those of
            # the returned CPDs, as for exact EM
            trans, init, ll = expected_counts(
                model, enc.values, enc.starts, enc.lengths, n_particles=self.n_particles,
                rng=rng, algorithm=self.algorithm, lag=self.lag,  # type: ignore[arg-type]
                resampling=self.resampling, ess_threshold=self.ess_threshold,
            )
            history.append(ll)
        if not np.isfinite(history[-1]):
            warnings.warn("particle EM: the log-likelihood estimate is -inf (an observation "
                          "impossible under the model)", RuntimeWarning, stacklevel=2)
        model.log_likelihood_history_ = list(history)
        model.n_iter_ = n_m_steps
        model.converged_ = converged
        model.confidence_counts_ = confidence_counts(model, trans)  # type: ignore[arg-type]
        model.initial_confidence_counts_ = {k: v.copy() for k, v in init.items()}  # type: ignore[union-attr]
        self.model_ = model
        self.log_likelihood_history_ = list(history)
        self.n_iter_ = n_m_steps
        self.converged_ = converged
        self.confidence_counts_ = model.confidence_counts_
        self.initial_confidence_counts_ = model.initial_confidence_counts_
        self.iteration_seconds_ = seconds
        return self


def fit_particle_em(
    model: DBN,
    data: Any,
    *,
    n_particles: int = 1000,
    max_iter: int = 100,
    tol: float = 1e-4,
    pseudo_count: float = 1.0,
    rng: np.random.Generator | None = None,
    progress: bool = False,
    algorithm: str = "smoother",
    lag: int | None = 10,
    resampling: str | Callable = "systematic",
    ess_threshold: float = 0.5,
    init: str = "random",
    patience: int = 3,
    hidden_evidence: bool = False,
) -> DBN:
    """``model.fit(data, method="particle", ...)``: :class:`ParticleEM` on ``model`` in place;
    returns ``model`` with ``log_likelihood_history_``, ``n_iter_``, ``converged_`` and
    ``confidence_counts_`` set."""
    ParticleEM(
        n_particles=n_particles, max_iter=max_iter, tol=tol, pseudo_count=pseudo_count,
        algorithm=algorithm, lag=lag, resampling=resampling, ess_threshold=ess_threshold,
        init=init, patience=patience, rng=rng, progress=progress,
    ).fit(model, data, hidden_evidence=hidden_evidence)
    return model
