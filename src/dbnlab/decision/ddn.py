"""One decision of the dynamic decision network: Algorithm 4 with confidence classes (§4.2, §4.3).

:class:`DecisionMaker` takes belief particles (any ``(N0, n_vars)`` array of joint states, e.g.
:meth:`dbnlab.inference.particle.ParticleFilter.sample`), resamples ``n_particles`` of them, projects
them under every candidate (:func:`dbnlab.decision.projection.project`) and chooses:

1. every candidate gets a *confidence*: the share of the CPD rows its particles went through that
   were well learned (training count >= ``min_count``);
2. candidates are put in classes by confidence thresholds, class 0 the most confident
   (:class:`ConfidenceClasses`);
3. if the best non-empty class is *confident enough* (class 0), the candidate of highest expected
   utility in it is chosen;
4. otherwise failure is avoided first: among the best non-empty class, the candidates whose
   projected failure probability is within ``fail_tolerance`` of the lowest (or within
   ``tie_z`` standard errors of the difference, whichever is larger), and among them the
   highest utility.

"Highest utility" allows for the Monte Carlo error of the estimates: the candidates whose
utility is within ``tie_z`` standard errors (of the difference) of the best one's are equal.
Every candidate projects the same particles with the same uniforms, so the difference is taken
particle by particle (a paired difference, :attr:`Projection.particle_levels`): what the
particles have in common -- where they start, the shared draws -- cancels, and only what the
candidates change is weighed. On the train maps (2 seeds x 48 efficient navigations, the
report's model) this took efficient from 95.8 % success in 43.1 s to 96.9 % in 42.0 s, against
the standard errors of two independent means. With
rewards in several priority levels (the ``mixed`` behaviour) this is lexicographic: level 0
first, then level 1 among the level-0 equals, and so on. Among the equals, failure is avoided
first (projected failure probability within ``fail_tolerance`` or ``tie_z`` standard errors of
the lowest), then the parameters in force are kept (no switching on noise) or, when they are not
among the equals, the candidates that change the fewest parameters (a parameter the model gives
no effect keeps its value), then the highest utility, then the lower candidate index.
Avoiding failure before keeping the parameters is what makes efficient safe, and it changes
them often. With the two rules the other way round (the parameters in force kept whenever
they are among the equals), efficient changed them 9.5 times a navigation instead of 25 on the
train maps (24 navigations, seed 12) and 8.6 instead of 27.9 on 8 fresh maps (``dbnlab maps
--n 8 --seed 777``, 32 navigations, seed 31), and it was faster and less safe: 21 of 24 in
37.4 s and 25 of 32 in 36.3 s, against 23 of 24 in 43.3 s and 32 of 32 in 44.4 s (hand-tuned:
24 of 24 in 49.6 s, 29 of 32 in 50.1 s).
With a ``guard`` candidate (the robot's configured set, ``DecisionSettings.guard_start``),
the candidates whose failure probability is clearly above the guard's (by more than
``fail_tolerance`` or ``tie_z`` standard errors of the paired difference) are left out before
the utilities are compared.
``use_confidence=False`` (the ablation) skips steps 1-4 and takes the highest utility over all
candidates with the same tie rules.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Any

import numpy as np

from dbnlab.checks import require_generator, require_int, require_real
from dbnlab.decision.projection import DEFAULT_MIN_COUNT, CompiledModel, Projection, project
from dbnlab.decision.rewards import Objective
from dbnlab.errors import ParameterError


@dataclasses.dataclass(frozen=True)
class ConfidenceClasses:
    """Confidence thresholds, decreasing: class 0 holds confidences >= ``thresholds[0]``, class
    k confidences in ``[thresholds[k], thresholds[k-1])``, the last class what is below all.
    Class 0 is the one "confident enough" to choose by utility alone."""

    thresholds: tuple[float, ...] = (0.9, 0.75, 0.5)

    def __post_init__(self) -> None:
        th = tuple(float(t) for t in self.thresholds)
        if not th or any(b >= a for a, b in zip(th, th[1:])) or not all(0.0 <= t <= 1.0 for t in th):
            raise ParameterError(f"confidence thresholds must be decreasing values in [0, 1], got {self.thresholds}")
        object.__setattr__(self, "thresholds", th)

    @property
    def n_classes(self) -> int:
        return len(self.thresholds) + 1

    def classify(self, confidence: np.ndarray) -> np.ndarray:
        """int ``(C,)`` class of each confidence (0 = most confident)."""
        conf = np.asarray(confidence, dtype=float)
        return (conf[:, None] < np.asarray(self.thresholds)[None, :]).sum(axis=1)


@dataclasses.dataclass(frozen=True)
class Decision:
    """The chosen candidate and what led to it.

    ``index``: row of ``candidates``; ``states``: ``{control: state name}``; ``rule``:
    ``"utility"`` (a confident class existed, or confidence not used) or ``"avoid-failure"``;
    ``classes``: ``(C,)`` confidence class per candidate; ``projection``: every candidate's
    utility, confidence and failure probability.
    """

    index: int
    states: dict[str, str]
    rule: str
    chosen_class: int
    classes: np.ndarray
    projection: Projection


def _paired_se(per_particle: np.ndarray, members: np.ndarray, best: int) -> np.ndarray:
    """``(M,)`` standard errors of ``mean(x[:, m] - x[:, best])`` for the ``members`` m, from
    per-particle values ``x`` ``(N, C)`` of particles projected with common random numbers."""
    x = np.asarray(per_particle, dtype=float)
    d = x[:, members] - x[:, [best]]
    n = d.shape[0]
    return np.sqrt(np.maximum(d.var(axis=0), 0.0) / max(n - 1, 1))


def _not_riskier(p_fail: np.ndarray, members: np.ndarray, ref: int, n: int, tolerance: float,
                 z: float, fail_particles: np.ndarray | None = None) -> np.ndarray:
    """bool ``(M,)``: which ``members``' failure probability is not clearly above candidate
    ``ref``'s, i.e. within ``max(tolerance, z * SE of the difference)``. With ``fail_particles``
    (bool ``(N, C)``, the particles projected with common random numbers), the SE is that of the
    paired difference; without, the binomial standard errors of ``n`` independent particles."""
    pf = p_fail[members]
    if fail_particles is not None:
        se_diff = _paired_se(fail_particles, members, int(ref))
    else:
        m = max(int(n), 1)
        se = np.sqrt(pf * (1.0 - pf) / m)
        se_ref = np.sqrt(p_fail[ref] * (1.0 - p_fail[ref]) / m)
        se_diff = np.sqrt(se * se + se_ref * se_ref)
    return pf <= p_fail[ref] + np.maximum(tolerance, z * se_diff)


def _least_failing(p_fail: np.ndarray, members: np.ndarray, n: int, tolerance: float,
                   z: float, fail_particles: np.ndarray | None = None) -> np.ndarray:
    """The ``members`` whose failure probability is not clearly above the lowest one's
    (:func:`_not_riskier`). Without the error term, the lowest of many noisy estimates (576
    candidates of 32 particles) would single out a different candidate at every decision."""
    best = int(members[np.argmin(p_fail[members])])
    return members[_not_riskier(p_fail, members, best, n, tolerance, z, fail_particles)]


def choose(
    projection: Projection,
    *,
    classes: ConfidenceClasses | None,
    fail_tolerance: float = 0.02,
    current: int | None = None,
    tie_z: float = 1.0,
    candidates: np.ndarray | None = None,
    guard: int | None = None,
) -> tuple[int, str, int, np.ndarray]:
    """``(index, rule, chosen class, classes (C,))`` by the rules of the module docstring.
    ``classes=None`` chooses by utility alone; ``candidates`` (int ``(C, n_controls)``), with
    ``current``, lets the tie-break prefer the candidates that change fewest controls;
    ``guard``: the candidate none may be clearly riskier than (module docstring)."""
    util = projection.utility
    p_fail = projection.p_fail
    c = util.shape[0]
    if classes is None:
        cls = np.zeros(c, dtype=np.int64)
        members = np.arange(c)
        rule = "utility"
        best_class = 0
    else:
        cls = classes.classify(projection.confidence)
        best_class = int(cls.min())
        members = np.flatnonzero(cls == best_class)
        if best_class == 0:
            rule = "utility"
        else:
            rule = "avoid-failure"
            members = _least_failing(p_fail, members, projection.n_particles, fail_tolerance, tie_z,
                                     projection.particle_fail)
    if guard is not None:
        # not clearly riskier than the guard candidate (the robot's configured set)
        ok = _not_riskier(p_fail, members, int(guard), projection.n_particles, fail_tolerance, tie_z,
                          projection.particle_fail)
        if ok.any():
            members = members[ok]
    levels = projection.utility_levels
    se = projection.utility_levels_se
    per = projection.particle_levels
    # priority levels and the last one alike: utilities within tie_z standard errors of the
    # difference from the best are equal (Monte Carlo noise, not the decision, would separate
    # them); the candidates share their particles and uniforms, so the difference is paired
    for lv in range(levels.shape[0]):
        u = levels[lv, members]
        b = int(np.argmax(u))
        if per is not None:
            se_diff = _paired_se(per[lv], members, int(members[b]))
        else:
            e = se[lv, members]
            se_diff = np.sqrt(e * e + e[b] * e[b])
        members = members[u >= u[b] - tie_z * se_diff]
    key = levels[-1]
    # among equals: failure first (within fail_tolerance or its Monte Carlo error), then the
    # candidate in force, then utility
    members = _least_failing(p_fail, members, projection.n_particles, fail_tolerance, tie_z,
                             projection.particle_fail)
    if current is not None:
        # fewest controls changed from the candidate in force (none: it is kept), so that a
        # parameter the model gives no effect keeps its value instead of drifting to the first
        # level; without the controls, only the candidate in force itself counts as unchanged
        if candidates is None:
            changed = (members != int(current)).astype(np.int64)
        else:
            cand = np.asarray(candidates)
            changed = (cand[members] != cand[int(current)][None, :]).sum(axis=1)
        members = members[changed == changed.min()]
    # lexsort: last key primary -> -utility, then p_fail, then index
    order = np.lexsort((members, p_fail[members], -key[members]))
    return int(members[order[0]]), rule, best_class, cls


class DecisionMaker:
    """Algorithm 4 over a fixed model, objective and candidate set.

    Parameters
    ----------
    model
        The learned DBN (with ``confidence_counts_`` unless ``use_confidence=False``).
    objective
        Rewards and discount (:func:`dbnlab.decision.rewards.preset`).
    n_particles
        Particles per candidate, resampled from the belief at every decision.
    horizon
        Projection steps at most (a particle stops earlier when it dies).
    classes, min_count, fail_tolerance
        The confidence mechanism (§4.3); see :class:`ConfidenceClasses`.
    tie_z
        Standard errors within which utilities of a higher priority level count as equal.
    use_confidence
        ``False``: choose by utility alone (the ablation).
    candidates
        int ``(C, n_controls)`` state indices of the controls (default: all combinations).
    hold
        ``None``: every candidate is projected held for the whole horizon (Algorithm 4); a
        number of steps: each candidate for that many steps, then the ``base`` candidate given
        to :meth:`decide` (:func:`dbnlab.decision.projection.project`).
    """

    def __init__(
        self,
        model,
        objective: Objective,
        *,
        n_particles: int = 100,
        horizon: int = 30,
        classes: ConfidenceClasses | None = None,
        min_count: float = DEFAULT_MIN_COUNT,
        fail_tolerance: float = 0.02,
        tie_z: float = 1.0,
        use_confidence: bool = True,
        controls: Sequence[str] | None = None,
        candidates: np.ndarray | None = None,
        hold: int | None = None,
    ) -> None:
        require_int(n_particles, "n_particles", minimum=1)
        require_int(horizon, "horizon", minimum=1)
        require_real(min_count, "min_count", minimum=0)
        require_real(fail_tolerance, "fail_tolerance", minimum=0)
        require_real(tie_z, "tie_z", minimum=0)
        if hold is not None:
            require_int(hold, "hold", minimum=1)
        if use_confidence and model.confidence_counts_ is None:
            raise ParameterError(
                "the model has no confidence counts (model.confidence_counts_, set by learning); "
                "learn it with fit() or decide with use_confidence=False"
            )
        self.model = model
        self.objective = objective
        self.n_particles = int(n_particles)
        self.horizon = int(horizon)
        self.confidence_classes = classes or ConfidenceClasses()
        self.classes = self.confidence_classes if use_confidence else None
        self.fail_tolerance = float(fail_tolerance)
        self.tie_z = float(tie_z)
        self.use_confidence = bool(use_confidence)
        if hold is not None and int(hold) < 1:
            raise ParameterError(f"hold must be >= 1 step (or None: the whole horizon), got {hold}")
        self.hold = None if hold is None else int(hold)
        self.compiled = CompiledModel(
            model, objective, controls=None if controls is None else tuple(controls),
            candidates=candidates, min_count=min_count,
        )

    @property
    def controls(self) -> tuple[str, ...]:
        return self.compiled.controls

    @functools.cached_property
    def filter_slices(self) -> Any:
        """The model compiled for the belief filter
        (:func:`dbnlab.inference.particle.compile_model`), once for every navigation decided
        with this maker."""
        from dbnlab.inference.particle import compile_model

        return compile_model(self.model)

    def share_filter_slices(self, other: DecisionMaker) -> None:
        """Take ``other``'s :attr:`filter_slices` (compiling them there if needed) instead of
        compiling this maker's own: the makers of several behaviours over one model then hold
        one copy (165 MB for the report's model, whose failure hazard has 1.2 x 10^7 entries).
        ``other`` must decide over this very model object."""
        if other.model is not self.model:
            raise ParameterError("share_filter_slices: the other decision maker is over another model")
        self.__dict__["filter_slices"] = other.filter_slices  # the cached_property's slot

    @property
    def candidates(self) -> np.ndarray:
        return self.compiled.candidates

    def candidate_index(self, states: Sequence[int]) -> int | None:
        """Row of ``candidates`` equal to the given control state indices, or ``None``."""
        hit = np.flatnonzero((self.candidates == np.asarray(states)[None, :]).all(axis=1))
        return int(hit[0]) if hit.size else None

    def decide(
        self,
        belief: np.ndarray,
        *,
        rng: np.random.Generator,
        weights: np.ndarray | None = None,
        current: int | None = None,
        base: int | None = None,
        guard: int | None = None,
    ) -> Decision:
        """Choose a candidate for the belief particles ``(N0, n_vars)`` (with optional
        ``weights (N0,)``); ``current`` is the candidate in force (tie-break); ``base`` the
        candidate projected after the first ``hold`` steps (needed when ``hold`` is set);
        ``guard`` the candidate none may be clearly riskier than (:func:`choose`)."""
        if self.hold is not None and base is None:
            raise ParameterError("a decision maker with hold needs base: the candidate projected after the held steps")
        n_cand = len(self.compiled.candidates)
        for what, k in (("current", current), ("base", base), ("guard", guard)):
            if k is not None and (require_int(k, what) < 0 or k >= n_cand):
                raise ParameterError(f"{what} must be a candidate index in 0..{n_cand - 1}, got {k!r}")
        belief = np.asarray(belief)
        if belief.ndim != 2 or belief.shape[0] == 0:
            raise ParameterError(f"belief must be (N0, n_vars) with N0 >= 1, got {belief.shape}")
        r_pick, r_proj = require_generator(rng).spawn(2)
        if weights is None:
            pick = r_pick.integers(0, belief.shape[0], size=self.n_particles)
        else:
            w = np.asarray(weights, dtype=float)
            if w.shape != (belief.shape[0],) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
                raise ParameterError(f"weights must be {belief.shape[0]} finite numbers >= 0 with a positive "
                                     f"sum (one per belief particle), got shape {w.shape}")
            pick = r_pick.choice(belief.shape[0], size=self.n_particles, p=w / w.sum())
        proj = project(self.compiled, belief[pick], horizon=self.horizon, rng=r_proj, hold=self.hold,
                       base=None if self.hold is None else self.compiled.candidates[int(base)])
        return self.choose(proj, current=current, guard=guard)

    def choose(self, projection: Projection, *, current: int | None = None,
               use_confidence: bool | None = None, guard: int | None = None) -> Decision:
        """The decision of this maker's rules for a projection (:func:`choose`);
        ``use_confidence=False`` takes the ablation's rule (utility alone) on the same projection,
        ``None`` this maker's own."""
        use = self.use_confidence if use_confidence is None else bool(use_confidence)
        classes = self.confidence_classes if use else None
        idx, rule, best_class, cls = choose(
            projection, classes=classes, fail_tolerance=self.fail_tolerance, current=current,
            tie_z=self.tie_z, candidates=self.compiled.candidates, guard=guard,
        )
        return Decision(idx, self.compiled.candidate_states(idx), rule, best_class, cls, projection)
