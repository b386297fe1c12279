"""The online controller: a parameter schedule that decides with the learned model (§4.2).

:class:`DDNSchedule` is a schedule in the simulator's sense (``schedule(log_so_far, t) ->
{parameter: value}``, called every second) but reads nothing of the simulator: only the raw-log
rows it is given, through the features' online path (:class:`dbnlab.features.dataset.OnlineObserver`,
which drops the ``truth_*`` columns), the saved model and its discretisers. A real robot's log in
the raw-log schema drives it the same way.

At every call:

1. the new raw rows become discrete observation rows (the model's variables);
2. the belief -- a particle filter over all the model's variables
   (:class:`dbnlab.inference.particle.ParticleFilter`) -- is updated with each new row;
3. :class:`dbnlab.decision.ddn.DecisionMaker` resamples it, projects every candidate and chooses;
4. the chosen control states are turned back into physical values by the discretisers' centers.

Before the first row exists (t = 0) the belief is the model's initial slice with nothing
observed. Every decision is kept in :attr:`DDNSchedule.decisions` (time, chosen candidate, rule,
every candidate's utility, confidence and failure probability) for the recordings.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from dbnlab.checks import require_int, require_real
from dbnlab.decision.ddn import ConfidenceClasses, DecisionMaker
from dbnlab.decision.rewards import DEFAULT_DISCOUNT, preset, require_discount
from dbnlab.errors import ModelError, ParameterError
from dbnlab.model.dbn import DBN

TWINS: dict[str, str] = {"efficient": "efficient-no-confidence"}
"""Behaviour -> its *twin*: the same objective, hence the same projections at every decision,
and another choice rule (the confidence ablation chooses by utility alone). While the twin's
rule picks the candidate the behaviour picked at every decision, the twin's navigation *is* the
behaviour's: the same parameters reach the simulator, so the same observations come back and
the same draws are made. :meth:`DDNSchedule.twin_view` hands that navigation over, so that the
runner simulates the twin only where a decision differed."""


@dataclasses.dataclass(frozen=True)
class DecisionSettings:
    """How the controller decides (the same for every behaviour of a comparison).

    ``n_belief``: particles of the belief filter; ``n_particles``: particles per candidate in a
    projection. The projection carries the mission status in expectation
    (:class:`dbnlab.decision.projection.CompiledModel`, ``expect_status``), which made a decision's
    Monte Carlo error about 2.8 times smaller at the same particles (the standard error of the
    paired difference of efficient's utility between 0.9 and 0.55 m/s, 200 particles of a
    navigation's belief: 0.0034 against 0.0094). With it, 50 particles decide more steadily
    than 100 did with a drawn status: repeating the decisions of the first 20 s of a hand-tuned
    navigation 9 times (:func:`dbnlab.decision.behaviors.decision_spread`, map u2718-05 of
    ``dbnlab maps --n 8 --seed 2718 --prefix u2718``), the repeats chose 1.65 different sets a
    second on average (the most frequent in 82 % of them), against 4.25 (48 %) with 100 drawn
    particles, 2.65 (72 %) with 300 and 1.2 (98 %) with 1000. Efficient with the report's
    model at 50 particles in expectation: on the train maps (24 navigations, seed 12) 23 of 24
    in 39.8 s, on 8 fresh maps (``dbnlab maps --n 8 --seed 777``, 32 navigations, seed 31) 29 of
    32 in 38.9 s, on the fresh maps of seed 2718 (32, seed 2718) 31 of 32 in 38.8 s; with 100
    drawn particles 23 of 24 in 43.3 s, 32 of 32 in 44.4 s and 26 of 32 in 42.3 s; with 1000
    drawn, on the 2718 maps, 28 of 32 in 35.0 s (hand-tuned: 24 of 24 in 49.6 s, 29 of 32 in
    50.1 s, 32 of 32 in 48.8 s). A decision at 50 particles in expectation takes about 1.4
    times as long as one at 100 drawn; ``horizon``: projection steps (0.4 s each) at most -- 250 steps (100 s, about
    twice a hand-tuned navigation) let about all particles die (end or fail) first, as
    Algorithm 4 projects them until they die; with 75 steps (30 s) a slow candidate's particles
    are cut off before they arrive and earn nothing, which favours fast, risky candidates (on
    the train maps efficient fell from 79 % to 54 % success); ``discount`` per step;
    ``min_count``, ``thresholds``, ``fail_tolerance``: the confidence mechanism (with the
    report's model every candidate is in class 0 at ``min_count=1``, and still at 20; at 50,
    between 27 and 576 of the 576 are, decision by decision, and efficient on the train maps,
    24 navigations, seed 12, succeeded in 23 of 24 in 48.1 s; at 20 with the thresholds
    (0.96, 0.9, 0.8) in 23 of 24 in 48.7 s; the defaults: 23 of 24 in 43.3 s; ``fail_tolerance=0``,
    the Monte Carlo error alone, changed nothing: 23 of 24 in 43.1 s, and on 8 fresh maps
    (``dbnlab maps --n 8 --seed 777``, 32 navigations, seed 31) 32 of 32 in 44.5 s against
    44.4 s); ``tie_z``:
    estimates within this many Monte Carlo standard errors of the best are equal
    (:func:`dbnlab.decision.ddn.choose`), and the tie goes to the candidate that changes fewest
    parameters: a larger ``tie_z`` keeps the set in force longer. With the report's model, at
    the discount 0.97 (the default before 0.975), efficient on the train maps (24 navigations, seed 12) and on 8 fresh maps
    (``dbnlab maps --n 8 --seed 777``, 32 navigations, seed 31): ``tie_z=1`` succeeded in 83 %
    and 88 % in 41.9 s and 40.4 s, changing parameters at 65 % of its decisions; 1.5 in 96 %
    and 97 % in 44.7 s and 45.5 s; 2 in 100 % and 97 % in 48.4 s and 48.9 s (hand-tuned on
    the fresh maps: 91 % in 50.1 s). Safety is bought with speed along one curve, and no
    value is both as safe as hand-tuned and 20 % faster. With the status in expectation (the
    defaults now), at the discount 0.975, on the train maps (24 navigations, seed 12) and the
    fresh maps of seeds 1618 and 777 (32 each, seeds 1618 and 31): ``tie_z=1`` 77 of 88 in
    39.0 s, ``tie_z=2`` 84 of 88 in 44.3 s, ``tie_z=3`` 86 of 88 in 48.9 s (hand-tuned: 83 of
    88 in 49.6 s; docs/findings.md). ``start``: ``{parameter: value}`` in
    force before the first decision (the robot's configured set), from which the tie-break
    changes as few parameters as the model's predictions call for; ``None``: no set in force
    at the start.
    ``hold_steps``: ``None`` (Algorithm 4) projects every candidate held for the whole
    horizon; a number of steps projects each candidate for that many steps and the ``start``
    set after them (a rollout of the robot's configured set: the candidates are compared on
    what changing the parameters now, for the next ``hold_steps`` steps, is worth). Not the
    default: on the train maps (48 efficient navigations, hand-tuned start, the report's model
    of 240 runs) Algorithm 4 succeeded in 92 % in 45.1 s, ``hold_steps=25`` (10 s) in 90 % in
    44.0 s, ``hold_steps=12`` in 81 % in 40.7 s: what the model sees of the next seconds'
    risk does not tell the safe moments to speed up from the others.
    ``guard_start``: ``True`` keeps out, at every decision, the candidates whose projected
    failure probability is clearly above the ``start`` set's (by more than ``fail_tolerance``
    or ``tie_z`` standard errors of the paired difference): the model's forecasts rank the sets
    by risk better than they measure it (:mod:`dbnlab.decision.calibration`), so the
    comparison with the configured set is the one they support. Not the default: efficient
    with the report's model, on the train maps (32 navigations, seed 12) and on 8 fresh maps
    (``dbnlab maps --n 8 --seed 777``, 32 navigations, seed 31), succeeded in 32 of 32 in
    46.3 s and 30 of 32 in 46.4 s, against 30 of 32 in 43.3 s and 32 of 32 in 44.4 s without
    it (hand-tuned: 31 of 32 in 49.9 s and 29 of 32 in 50.1 s): as safe, and 2.5 s slower.
    With the status in expectation (the defaults now) the guard holds the hand-tuned set's
    time: on the train maps (24 navigations, seed 12) and the fresh maps of seeds 1618 and 777
    (32 each, seeds 1618 and 31) 84 of 88 in 48.6 s, with ``fail_tolerance=0.05`` 86 of 88 in
    47.5 s, with 0.1 80 of 88 in 41.5 s (without the guard 77 of 88 in 39.0 s; hand-tuned 83
    of 88 in 49.6 s).
    """

    n_belief: int = 300
    n_particles: int = 50
    horizon: int = 250
    discount: float = DEFAULT_DISCOUNT
    min_count: float = 1.0
    thresholds: tuple[float, ...] = (0.9, 0.75, 0.5)
    fail_tolerance: float = 0.02
    tie_z: float = 1.0
    start: Mapping[str, float] | None = None
    hold_steps: int | None = None
    guard_start: bool = False

    def __post_init__(self) -> None:
        """Check every setting here, before any navigation runs: a wrong value names the
        setting (:class:`ParameterError`)."""
        def what(name: str) -> str:
            return f"decision setting {name}"

        for name in ("n_belief", "n_particles", "horizon"):
            require_int(getattr(self, name), what(name), minimum=1)
        require_discount(self.discount, what("discount"))
        for name in ("min_count", "fail_tolerance", "tie_z"):
            require_real(getattr(self, name), what(name), minimum=0)
        if isinstance(self.thresholds, str | bytes) or not isinstance(self.thresholds, Sequence):
            raise ParameterError(f"{what('thresholds')} must be a list of numbers, got {self.thresholds!r}")
        th = tuple(require_real(t, what("thresholds")) for t in self.thresholds)
        ConfidenceClasses(th)  # decreasing, in [0, 1]
        object.__setattr__(self, "thresholds", th)
        if self.hold_steps is not None:
            require_int(self.hold_steps, what("hold_steps"), minimum=1)
        if not isinstance(self.guard_start, bool | np.bool_):
            raise ParameterError(f"{what('guard_start')} must be true or false, got {self.guard_start!r}")
        if self.start is not None:
            if not isinstance(self.start, Mapping):
                raise ParameterError(f"{what('start')} must map each control to a value, got {self.start!r}")
            start = {str(k): require_real(v, f"{what('start')}[{k!r}]") for k, v in self.start.items()}
            object.__setattr__(self, "start", start)

    def decision_maker(self, model: DBN, behavior: str, *, use_confidence: bool = True) -> DecisionMaker:
        """The :class:`~dbnlab.decision.ddn.DecisionMaker` of these settings for ``behavior``'s
        objective (:func:`dbnlab.decision.rewards.preset`)."""
        return DecisionMaker(
            model, preset(behavior, discount=self.discount), n_particles=self.n_particles,
            horizon=self.horizon, classes=ConfidenceClasses(self.thresholds), min_count=self.min_count,
            fail_tolerance=self.fail_tolerance, use_confidence=use_confidence, tie_z=self.tie_z,
            hold=self.hold_steps,
        )

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | None) -> DecisionSettings:
        values = dict(values or {})
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ParameterError(f"unknown decision setting(s) {unknown}; known: {sorted(known)}")
        return cls(**values)


@dataclasses.dataclass(frozen=True)
class DecisionRecord:
    """One decision: ``t`` (s), the chosen candidate and its control values, the rule used, and
    ``(C,)`` arrays of every candidate's utility, confidence, confidence class and failure
    probability; ``seconds``: wall-clock time of the decision."""

    t: float
    index: int
    values: dict[str, float]
    rule: str
    chosen_class: int
    utility: np.ndarray
    confidence: np.ndarray
    classes: np.ndarray
    p_fail: np.ndarray
    seconds: float


def initial_belief(model: DBN, n: int, *, rng: np.random.Generator,
                   compiled: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """``(particles (n, n_vars), weights (n,))``: the model's initial slice with nothing
    observed (a navigation's start, before its first row); ``compiled``: the model's
    :func:`dbnlab.inference.particle.compile_model`, when the caller keeps it."""
    from dbnlab.inference.particle import ParticleFilter

    pf = ParticleFilter(model, n, rng=rng, compiled=compiled)
    pf.start(np.full(len(model.names), -1, dtype=np.int64))
    return pf.particles, pf.weights


def control_values(model: DBN, controls: Sequence[str]) -> dict[str, np.ndarray]:
    """``{control: (card,) physical value of each state}`` from the model's discretisers
    (``model.metadata["discretisers"]``), or from state names that are numbers."""
    meta = model.metadata.get("discretisers")
    out: dict[str, np.ndarray] = {}
    ds = None
    if meta is not None:
        from dbnlab.features.discretise import Discretisers

        ds = Discretisers.from_json(meta)
    for c in controls:
        states = model.states(c)
        if ds is not None and c in ds:
            d = ds[c]
            out[c] = np.array([d.value_of(s) for s in states], dtype=float)
            continue
        try:
            out[c] = np.array([float(s) for s in states])
        except ValueError:
            raise ModelError(
                f"control {c!r}: the model has no discretiser for it and its states {list(states)} "
                "are not numbers; cannot turn a decision into a parameter value"
            ) from None
    return out


class DDNSchedule:
    """A parameter schedule that decides with the model (see the module docstring).

    Parameters
    ----------
    model
        The learned DBN, with ``metadata["discretisers"]`` and ``confidence_counts_``.
    behavior
        ``efficient``, ``friendly``, ``mixed`` (:func:`dbnlab.decision.rewards.preset`), or
        ``efficient-no-confidence`` (efficient, choosing by utility alone).
    settings
        :class:`DecisionSettings`.
    rng
        Every random draw of the belief and the decisions.
    observer
        Turns raw rows into discrete rows; default the features' online path with the model's
        discretisers. Anything with ``update(log_so_far) -> DataFrame`` of the run's discrete
        rows so far (state names, one column per observed variable); one that also has
        ``advance(log_so_far) -> n_rows`` and ``frame(start)`` hands over only the new rows,
        and one with ``advance``, ``codes(start)`` and ``discretisers``, as
        :class:`~dbnlab.features.dataset.OnlineObserver`, hands them over as the
        discretisers' state indices (no table is built between them).
    twin
        Also apply, at every decision, the rule of the behaviour's twin (:data:`TWINS`) to the
        same projection, until the first decision where it picks another candidate
        (:attr:`twin_diverged_at`); :meth:`twin_view` is then the twin's navigation.
    """

    log_rows = None  # the whole run so far (the online features need every tick once)

    def __init__(
        self,
        model: DBN,
        behavior: str,
        *,
        settings: DecisionSettings | None = None,
        rng: np.random.Generator,
        observer: Any = None,
        decision_maker: DecisionMaker | None = None,
        twin: bool = False,
    ) -> None:
        from dbnlab.inference.particle import ParticleFilter

        if twin and behavior not in TWINS:
            raise ParameterError(f"behaviour {behavior!r} has no twin; twins: {TWINS}")

        self.model = model
        self.behavior = behavior
        self.name = behavior
        self.settings = settings or DecisionSettings()
        s = self.settings
        use_conf = behavior != "efficient-no-confidence"
        if s.hold_steps is not None and s.start is None:
            raise ParameterError("decision setting hold_steps needs start: the parameter set "
                                 "the projection returns to after the held steps")
        self.maker = decision_maker or s.decision_maker(
            model, "efficient" if not use_conf else behavior, use_confidence=use_conf)
        self.values = control_values(model, self.maker.controls)
        if observer is None:
            from dbnlab.features.dataset import OnlineObserver

            meta = model.metadata.get("discretisers")
            if meta is None:
                raise ModelError("the model has no metadata['discretisers']; the online features need them")
            observer = OnlineObserver(meta)
        self.observer = observer
        self.rng = rng
        self._r_filter, self._r_decide = rng.spawn(2)
        self._pf_cls = ParticleFilter
        self.filter: Any = None
        self.n_fed = 0
        self.current: int | None = self._start_candidate(s.start)
        self.base: int | None = self.current if s.hold_steps is not None else None
        if s.guard_start and s.start is None:
            raise ParameterError("decision setting guard_start needs start: the parameter set "
                                 "no candidate may be riskier than")
        self.guard: int | None = self.current if s.guard_start else None
        self.decisions: list[DecisionRecord] = []
        self.twin_decisions: list[DecisionRecord] | None = [] if twin else None
        self.twin_diverged_at: float | None = None
        self._observed = list(model.observed)
        self._lookup = {n: {st: i for i, st in enumerate(model.states(n))} for n in self._observed}
        self._category_tables: dict[tuple[str, tuple[str, ...]], np.ndarray] = {}
        self._code_plan: tuple[Any, list[tuple[int, int, np.ndarray]]] | None = None
        self.n_unknown_values = 0

    def _start_candidate(self, start: Mapping[str, float] | None) -> int | None:
        """The candidate of the ``start`` parameter set (each value to its nearest state), or
        ``None``; :class:`ParameterError` when it misses a control or names an unknown one."""
        if start is None:
            return None
        controls = self.maker.controls
        missing = [c for c in controls if c not in start]
        unknown = sorted(set(start) - set(controls))
        if missing or unknown:
            raise ParameterError(
                f"decision setting start: missing {missing}, unknown {unknown}; it needs one value "
                f"for each control {list(controls)}"
            )
        states = [int(np.argmin(np.abs(self.values[c] - float(start[c])))) for c in controls]
        return self.maker.candidate_index(states)

    # ------------------------------------------------------------------ observations
    def _encode(self, rows: pd.DataFrame) -> np.ndarray:
        """int64 ``(K, n_vars)`` model state indices of discrete rows, -1 where missing/hidden.

        A value that is not a state of the model's variable (a model and discretisers that do
        not match) is treated as missing and counted in :attr:`n_unknown_values`; the model
        marginalises it."""
        model = self.model
        out = np.full((len(rows), len(model.names)), -1, dtype=np.int64)
        for name in self._observed:
            if name not in rows.columns:
                continue
            lookup = self._lookup[name]
            j = model.index(name)
            col = rows[name]
            if isinstance(col.dtype, pd.CategoricalDtype):
                # the category -> state table once per category set (-2: not a state)
                cats = tuple(map(str, col.cat.categories))
                table = self._category_tables.get((name, cats))
                if table is None:
                    table = np.array([lookup.get(c, -2) for c in cats] + [-1], dtype=np.int64)
                    self._category_tables[(name, cats)] = table
                got = table[col.cat.codes.to_numpy()]  # code -1 (missing) picks the last: -1
                unknown = got == -2
                self.n_unknown_values += int(unknown.sum())
                out[:, j] = np.where(unknown, -1, got)
                continue
            for k, v in enumerate(col.astype(object).to_numpy()):
                if v is None or v is pd.NA or (isinstance(v, float) and np.isnan(v)):
                    continue
                code = lookup.get(str(v))
                if code is None:
                    self.n_unknown_values += 1
                    continue
                out[k, j] = code
        return out

    def _encode_codes(self, codes: np.ndarray, discretisers: Any) -> np.ndarray:
        """:meth:`_encode` of rows given as the observer's state indices (``(K, variables)``,
        one column per discretiser in their order, -1: missing), with the same treatment of
        values that are not states of the model; the index tables are built once per
        discretisers object."""
        plan = self._code_plan
        if plan is None or plan[0] is not discretisers:
            cols = []
            for k, (name, d) in enumerate(discretisers.items()):
                if name in self._lookup:
                    lookup = self._lookup[name]
                    table = np.array([lookup.get(str(st), -2) for st in d.states] + [-1], dtype=np.int64)
                    cols.append((k, self.model.index(name), table))
            plan = self._code_plan = (discretisers, cols)
        out = np.full((len(codes), len(self.model.names)), -1, dtype=np.int64)
        for k, j, table in plan[1]:
            got = table[codes[:, k]]  # -1 (missing) picks the last entry: -1
            unknown = got == -2
            if unknown.any():
                self.n_unknown_values += int(unknown.sum())
                got = np.where(unknown, -1, got)
            out[:, j] = got
        return out

    def _feed(self, log_so_far: pd.DataFrame) -> None:
        if hasattr(self.observer, "codes"):  # the online features' state indices, no table between
            n = self.observer.advance(log_so_far)
            observer = self.observer
            def rows_from(start: int) -> np.ndarray:
                return self._encode_codes(observer.codes(start), observer.discretisers)
        elif hasattr(self.observer, "advance"):  # the online features: only the new rows are built
            n = self.observer.advance(log_so_far)
            def rows_from(start: int) -> np.ndarray:
                return self._encode(self.observer.frame(start))
        else:
            obs = self.observer.update(log_so_far)
            n = len(obs)
            def rows_from(start: int) -> np.ndarray:
                return self._encode(obs.iloc[start:])
        if n < self.n_fed:  # a new run: start again
            self.filter, self.n_fed = None, 0
        if n == self.n_fed:
            return
        rows = rows_from(self.n_fed)
        for row in rows:
            if self.filter is None:
                self.filter = self._pf_cls(self.model, self.settings.n_belief, rng=self._r_filter,
                                           compiled=self.maker.filter_slices)
                self.filter.start(row)
            else:
                self.filter.step(row)
        self.n_fed = n

    def belief(self) -> tuple[np.ndarray, np.ndarray]:
        """``(particles (N, n_vars), weights (N,))`` of the current belief (the initial slice
        with nothing observed before the first row)."""
        if self.filter is None:
            return initial_belief(self.model, self.settings.n_belief, rng=self._r_filter,
                                  compiled=self.maker.filter_slices)
        return self.filter.particles, self.filter.weights

    # ------------------------------------------------------------------ the schedule
    def __call__(self, log_so_far: pd.DataFrame, t: float) -> dict[str, float]:
        t0 = time.perf_counter()
        self._feed(log_so_far)
        particles, weights = self.belief()
        current = self.current
        d = self.maker.decide(particles, weights=weights, rng=self._r_decide, current=current,
                              base=self.base, guard=self.guard)
        self.current = d.index
        values = {c: float(self.values[c][int(s)]) for c, s in zip(self.maker.controls, self.maker.candidates[d.index])}
        record = DecisionRecord(
            t=float(t), index=d.index, values=values, rule=d.rule, chosen_class=d.chosen_class,
            utility=d.projection.utility, confidence=d.projection.confidence, classes=d.classes,
            p_fail=d.projection.p_fail, seconds=time.perf_counter() - t0,
        )
        self.decisions.append(record)
        if self.twin_decisions is not None and self.twin_diverged_at is None:
            # the twin's rule on the same projection, from the same candidate in force
            dt = self.maker.choose(d.projection, current=current, use_confidence=False,
                                   guard=self.guard)
            if dt.index != d.index:
                self.twin_diverged_at = float(t)
            else:
                self.twin_decisions.append(dataclasses.replace(
                    record, rule=dt.rule, chosen_class=dt.chosen_class, classes=dt.classes))
        return values

    def twin_view(self) -> DDNSchedule | None:
        """The twin behaviour's schedule for this navigation (its name, its decisions: the
        twin rule's records, same times, utilities and seconds) when the twin's rule picked this
        schedule's candidate at every decision; ``None`` when it diverged or no twin was
        followed. The navigation, seen from the simulator, is the twin's own (:data:`TWINS`)."""
        if self.twin_decisions is None or self.twin_diverged_at is not None:
            return None
        view = copy.copy(self)
        view.behavior = view.name = TWINS[self.behavior]
        view.decisions, view.twin_decisions = list(self.twin_decisions), None
        return view

    def decisions_frame(self) -> pd.DataFrame:
        """One row per decision: t, candidate, rule, class, chosen utility / confidence /
        failure probability, best utility overall, seconds, and the chosen values."""
        rows = []
        for r in self.decisions:
            row = {"t": r.t, "candidate": r.index, "rule": r.rule, "class": r.chosen_class,
                   "utility": float(r.utility[r.index]), "confidence": float(r.confidence[r.index]),
                   "p_fail": float(r.p_fail[r.index]), "best_utility": float(r.utility.max()),
                   "seconds": r.seconds}
            row.update(r.values)
            rows.append(row)
        return pd.DataFrame(rows)
