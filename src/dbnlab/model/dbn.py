"""A discrete two-slice Dynamic Bayesian Network: variables, graph and CPD tensors.

The model holds no algorithm. Inference (:mod:`dbnlab.inference`) and learning
(:mod:`dbnlab.learning`) take it as an argument; the methods of :class:`DBN` that run them
(``filter``, ``fit``, ...) are thin delegations kept for convenience.

Conventions
-----------
- A variable has a name, an ordered tuple of state names and a ``hidden`` flag.
- The *transition slice* gives every variable at time t its parents as ``(name, lag)`` pairs:
  lag 0 is a parent in the same slice t, lag 1 a parent in slice t-1.
- The *initial slice* (t = 0 of every run) gives every variable its parents by name, all in
  slice 0. By default it keeps the lag-0 parents of the transition slice.
- A CPD is an ndarray of shape ``(*parent_cardinalities, cardinality)`` in the order of the
  variable's parent list, normalised over the last axis: ``cpd[i, j, :] = P(X | pa_1=i, pa_2=j)``.
- *Root* variables are observed variables without parents in either slice (the controllable
  parameters of the navigation model). Their CPDs are part of the model and of its likelihood.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from dbnlab.errors import ModelError

ParentRef = tuple[str, int]


@dataclasses.dataclass(frozen=True)
class Variable:
    """A discrete variable: its name, its ordered state names, whether it is hidden."""

    name: str
    states: tuple[str, ...]
    hidden: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ModelError(f"variable name must be a non-empty string, got {self.name!r}")
        if self.name == "run":
            raise ModelError("'run' is the run column of the data, not a variable name")
        if isinstance(self.states, str | bytes) or not isinstance(self.states, Iterable):
            raise ModelError(f"states of {self.name!r} must be a sequence of state names, got {self.states!r}")
        if not isinstance(self.hidden, bool | np.bool_):
            raise ModelError(f"hidden of {self.name!r} must be True or False, got {self.hidden!r}")
        object.__setattr__(self, "hidden", bool(self.hidden))
        states = tuple(str(s) for s in self.states)
        object.__setattr__(self, "states", states)
        if len(states) < 1:
            raise ModelError(f"variable {self.name!r} has no states")
        if len(set(states)) != len(states):
            raise ModelError(f"variable {self.name!r} has duplicated state names: {list(states)}")

    @property
    def cardinality(self) -> int:
        return len(self.states)

    @classmethod
    def with_cardinality(cls, name: str, cardinality: int, hidden: bool = False) -> Variable:
        """A variable whose states are named ``"0" .. "k-1"``."""
        if isinstance(cardinality, bool) or not isinstance(cardinality, int | np.integer):
            raise ModelError(f"cardinality of {name!r} must be a whole number, got {cardinality!r}")
        return cls(name, tuple(str(i) for i in range(int(cardinality))), hidden)


def _normalise_parents(
    names: Sequence[str], parents: Mapping[str, Iterable[Any]] | None
) -> dict[str, tuple[ParentRef, ...]]:
    out: dict[str, tuple[ParentRef, ...]] = {}
    parents = dict(parents or {})
    unknown = sorted(set(parents) - set(names))
    if unknown:
        raise ModelError(f"parents given for unknown variable(s): {unknown}")
    for name in names:
        refs = []
        given = parents.get(name) or ()
        if isinstance(given, str) or not isinstance(given, Iterable):
            raise ModelError(f"parents of {name!r} must be a list of names or (name, lag) pairs, got {given!r}")
        for ref in given:
            if isinstance(ref, str):
                ref = (ref, 0)
            try:
                pname, lag = ref
            except (TypeError, ValueError):
                raise ModelError(
                    f"parent of {name!r} must be a (name, lag) pair, got {ref!r}"
                ) from None
            if pname not in names:
                raise ModelError(f"variable {name!r} has an unknown parent {pname!r}")
            if isinstance(lag, bool) or lag not in (0, 1):
                raise ModelError(
                    f"parent {pname!r} of {name!r} has lag {lag!r}; only 0 (same slice) and "
                    "1 (previous slice) are allowed"
                )
            if lag == 0 and pname == name:
                raise ModelError(f"variable {name!r} cannot be its own parent in the same slice")
            refs.append((str(pname), int(lag)))
        if len(set(refs)) != len(refs):
            raise ModelError(f"variable {name!r} lists a parent twice: {refs}")
        out[name] = tuple(refs)
    return out


def _topological_order(names: Sequence[str], edges: Mapping[str, Iterable[str]], slice_: str) -> tuple[str, ...]:
    """Kahn's algorithm, stable in the variables' order; ``edges[child]`` lists its parents."""
    pending = {n: set(edges.get(n, ())) for n in names}
    order: list[str] = []
    while pending:
        ready = [n for n in names if n in pending and not pending[n]]
        if not ready:
            cycle = sorted(pending)
            raise ModelError(f"the {slice_} slice has a cycle among {cycle}")
        for n in ready:
            order.append(n)
            del pending[n]
        for deps in pending.values():
            deps.difference_update(ready)
    return tuple(order)


class DBN:
    """A discrete two-slice DBN with hidden variables.

    Parameters
    ----------
    variables
        The variables, in a fixed order (the order of data columns and of ``names``).
    parents
        ``{name: [(parent, lag), ...]}`` for the transition slice; lag 0 = slice t, 1 = slice t-1.
        A bare string means lag 0. Variables not listed have no parents.
    initial_parents
        ``{name: [parent, ...]}`` for the initial slice (all lag 0). Default: the lag-0 parents of
        the transition slice.
    transition, initial
        CPD tensors by variable name (see the module docstring). Missing ones are uniform.
    metadata
        JSON-serialisable extras saved with the model (discretisers, structure variant, ...).
    """

    def __init__(
        self,
        variables: Sequence[Variable],
        parents: Mapping[str, Iterable[Any]] | None = None,
        initial_parents: Mapping[str, Iterable[str]] | None = None,
        transition: Mapping[str, np.ndarray] | None = None,
        initial: Mapping[str, np.ndarray] | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        variables = tuple(variables)
        if not variables:
            raise ModelError("a DBN needs at least one variable")
        for v in variables:
            if not isinstance(v, Variable):
                raise ModelError(f"expected dbnlab.Variable objects, got {type(v).__name__}")
        names = [v.name for v in variables]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ModelError(f"duplicated variable names: {dupes}")
        self.variables: tuple[Variable, ...] = variables
        self._by_name = {v.name: v for v in variables}
        self._index = {v.name: i for i, v in enumerate(variables)}

        self.parents: dict[str, tuple[ParentRef, ...]] = _normalise_parents(names, parents)
        if initial_parents is None:
            init = {n: [p for p, lag in refs if lag == 0] for n, refs in self.parents.items()}
        else:
            init = {n: list(ps) for n, ps in dict(initial_parents).items()}
            for n, ps in init.items():
                for p in ps:
                    if not isinstance(p, str):
                        raise ModelError(
                            f"initial-slice parent of {n!r} must be a variable name, got {p!r}"
                        )
        init_refs = _normalise_parents(names, {n: [(p, 0) for p in ps] for n, ps in init.items()})
        self.initial_parents: dict[str, tuple[str, ...]] = {
            n: tuple(p for p, _ in refs) for n, refs in init_refs.items()
        }
        self.order: tuple[str, ...] = _topological_order(
            names, {n: [p for p, lag in r if lag == 0] for n, r in self.parents.items()}, "transition"
        )
        self.initial_order: tuple[str, ...] = _topological_order(
            names, self.initial_parents, "initial"
        )

        self.transition: dict[str, np.ndarray] = {}
        self.initial: dict[str, np.ndarray] = {}
        transition = dict(transition or {})
        initial = dict(initial or {})
        for label, given in (("transition", transition), ("initial", initial)):
            unknown = sorted(set(given) - set(names))
            if unknown:
                raise ModelError(f"{label} CPDs given for unknown variable(s): {unknown}")
        for n in names:
            self.transition[n] = self._check_cpd(n, transition.get(n), self.transition_shape(n), "transition")
            self.initial[n] = self._check_cpd(n, initial.get(n), self.initial_shape(n), "initial")
        self.metadata: dict[str, Any] = dict(metadata or {})
        # Learned attributes (set by estimators; saved with the model when present).
        self.confidence_counts_: dict[str, np.ndarray] | None = None
        self.initial_confidence_counts_: dict[str, np.ndarray] | None = None
        self.log_likelihood_history_: list[float] = []
        self.n_iter_: int = 0
        self.converged_: bool | None = None

    # ------------------------------------------------------------------ structure queries
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.variables)

    @property
    def hidden(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.variables if v.hidden)

    @property
    def observed(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.variables if not v.hidden)

    @property
    def roots(self) -> tuple[str, ...]:
        """Observed variables without parents in either slice (the controllable inputs)."""
        return tuple(
            n for n in self.observed if not self.parents[n] and not self.initial_parents[n]
        )

    def variable(self, name: str) -> Variable:
        try:
            return self._by_name[name]
        except KeyError:
            raise ModelError(f"unknown variable {name!r}; the model has {list(self.names)}") from None

    def index(self, name: str) -> int:
        self.variable(name)
        return self._index[name]

    def cardinality(self, name: str) -> int:
        return self.variable(name).cardinality

    def states(self, name: str) -> tuple[str, ...]:
        return self.variable(name).states

    @property
    def cardinalities(self) -> dict[str, int]:
        return {v.name: v.cardinality for v in self.variables}

    def transition_shape(self, name: str) -> tuple[int, ...]:
        return tuple(self.cardinality(p) for p, _ in self.parents[name]) + (self.cardinality(name),)

    def initial_shape(self, name: str) -> tuple[int, ...]:
        return tuple(self.cardinality(p) for p in self.initial_parents[name]) + (self.cardinality(name),)

    def children(self, name: str) -> tuple[ParentRef, ...]:
        """Transition-slice children of ``name`` as ``(child, lag)`` pairs."""
        self.variable(name)
        return tuple((c, lag) for c, refs in self.parents.items() for p, lag in refs if p == name)

    @property
    def n_parameters(self) -> int:
        """Free parameters of the transition and initial CPDs."""
        total = 0
        for n in self.names:
            for shape in (self.transition_shape(n), self.initial_shape(n)):
                total += int(np.prod(shape[:-1])) * (shape[-1] - 1)
        return total

    @property
    def table_size(self) -> int:
        """Number of entries of every CPD tensor (transition + initial slice)."""
        return int(
            sum(np.prod(self.transition_shape(n)) + np.prod(self.initial_shape(n)) for n in self.names)
        )

    # ------------------------------------------------------------------ CPD handling
    def _check_cpd(self, name: str, cpd: Any, shape: tuple[int, ...], label: str) -> np.ndarray:
        if cpd is None:
            return np.full(shape, 1.0 / shape[-1])
        try:
            arr = np.array(cpd, dtype=float)
        except (TypeError, ValueError) as err:
            raise ModelError(f"{label} CPD of {name!r} is not an array of numbers ({err})") from None
        if arr.shape != shape:
            raise ModelError(
                f"{label} CPD of {name!r} has shape {arr.shape}, expected {shape} "
                f"(parents {self._parent_labels(name, label)} then {name!r})"
            )
        if not np.all(np.isfinite(arr)):
            raise ModelError(f"{label} CPD of {name!r} contains NaN or inf")
        if np.any(arr < 0):
            raise ModelError(f"{label} CPD of {name!r} has negative entries")
        sums = arr.sum(axis=-1)
        if sums.ndim == 0 and abs(float(sums) - 1.0) > 1e-6:  # no parents: argwhere sees nothing
            raise ModelError(f"{label} CPD of {name!r} does not sum to one (sum {float(sums):.6g})")
        bad = np.argwhere(np.abs(sums - 1.0) > 1e-6)
        if bad.size:
            where = tuple(int(i) for i in bad[0])
            raise ModelError(
                f"{label} CPD of {name!r} does not sum to one over {name!r} at parent "
                f"configuration {where} (sum {sums[where]:.6g})"
            )
        return arr

    def _parent_labels(self, name: str, label: str) -> list[str]:
        if label == "initial":
            return list(self.initial_parents[name])
        return [f"{p}[t-{lag}]" if lag else p for p, lag in self.parents[name]]

    def set_cpds(
        self,
        transition: Mapping[str, np.ndarray] | None = None,
        initial: Mapping[str, np.ndarray] | None = None,
    ) -> DBN:
        """Replace some CPDs (validated); returns ``self``."""
        for n, cpd in (transition or {}).items():
            self.transition[n] = self._check_cpd(n, cpd, self.transition_shape(self.variable(n).name), "transition")
        for n, cpd in (initial or {}).items():
            self.initial[n] = self._check_cpd(n, cpd, self.initial_shape(self.variable(n).name), "initial")
        return self

    def copy(self) -> DBN:
        """A deep copy (CPDs, metadata, learned attributes)."""
        new = DBN(
            self.variables,
            self.parents,
            self.initial_parents,
            {n: a.copy() for n, a in self.transition.items()},
            {n: a.copy() for n, a in self.initial.items()},
            _deepcopy_json(self.metadata),
        )
        if self.confidence_counts_ is not None:
            new.confidence_counts_ = {n: a.copy() for n, a in self.confidence_counts_.items()}
        if self.initial_confidence_counts_ is not None:
            new.initial_confidence_counts_ = {
                n: a.copy() for n, a in self.initial_confidence_counts_.items()
            }
        new.log_likelihood_history_ = list(self.log_likelihood_history_)
        new.n_iter_ = self.n_iter_
        new.converged_ = self.converged_
        return new

    @classmethod
    def random(
        cls,
        variables: Sequence[Variable],
        parents: Mapping[str, Iterable[Any]] | None = None,
        initial_parents: Mapping[str, Iterable[str]] | None = None,
        *,
        rng: np.random.Generator,
        concentration: float = 1.0,
        metadata: Mapping[str, Any] | None = None,
    ) -> DBN:
        """A model with every CPD row drawn from a symmetric Dirichlet(``concentration``)."""
        skeleton = cls(variables, parents, initial_parents, metadata=metadata)
        return skeleton.randomize(rng=rng, concentration=concentration)

    def randomize(self, *, rng: np.random.Generator, concentration: float = 1.0) -> DBN:
        """Redraw every CPD row from a symmetric Dirichlet(``concentration``); returns ``self``."""
        from dbnlab.checks import require_generator, require_real
        from dbnlab.errors import ParameterError

        require_generator(rng)
        if require_real(concentration, "concentration") <= 0:
            raise ParameterError(f"concentration must be a positive number, got {concentration!r}")
        for n in self.names:
            for table in (self.transition, self.initial):
                shape = table[n].shape
                draws = rng.gamma(concentration, size=shape) + 1e-12
                table[n] = draws / draws.sum(axis=-1, keepdims=True)
        return self

    # ------------------------------------------------------------------ inference (delegations)
    def log_likelihood(self, data: Any, *, hidden_evidence: bool = False) -> float:
        """Natural log of P(all observed columns | model), summed over runs (exact).

        The CPDs of observed root variables are included. ``data``: a DataFrame as described
        in :mod:`dbnlab.model.data` (or an :class:`~dbnlab.model.data.Encoded`). Missing values
        are summed out exactly (see :mod:`dbnlab.inference.exact`).
        """
        from dbnlab.inference import exact

        return exact.log_likelihood(self, data, hidden_evidence=hidden_evidence)

    def filter(
        self,
        data: Any,
        *,
        hidden_evidence: bool = False,
        method: str = "exact",
        n_particles: int = 1000,
        rng: np.random.Generator | None = None,
    ) -> dict[str, np.ndarray]:
        """``{hidden name: (T, cardinality)}``: row t the marginal given the rows up to t of its run.

        ``method="exact"`` (default) works over the joint hidden state; ``method="particle"``
        estimates the marginals with ``n_particles`` particles drawn from ``rng``
        (:func:`dbnlab.inference.particle.filter_marginals`), for joint states too large for
        exact inference.
        """
        if method == "exact":
            from dbnlab.inference import exact

            return exact.filter_marginals(self, data, hidden_evidence=hidden_evidence)
        if method == "particle":
            from dbnlab.errors import ParameterError
            from dbnlab.inference import particle

            if rng is None:
                raise ParameterError("filter(method='particle') needs rng=np.random.Generator")
            return particle.filter_marginals(
                self, data, n_particles=n_particles, rng=rng, hidden_evidence=hidden_evidence
            )
        from dbnlab.errors import ParameterError

        raise ParameterError(f"method must be 'exact' or 'particle', got {method!r}")

    def smooth(self, data: Any, *, hidden_evidence: bool = False) -> dict[str, np.ndarray]:
        """``{hidden name: (T, cardinality)}``: row t the marginal given the whole of its run."""
        from dbnlab.inference import exact

        return exact.smooth_marginals(self, data, hidden_evidence=hidden_evidence)

    def viterbi(self, data: Any, *, hidden_evidence: bool = False) -> Any:
        """DataFrame (data's index), one column per hidden variable: the most probable joint
        hidden trajectory of each run, as state names."""
        from dbnlab.inference import exact

        return exact.viterbi(self, data, hidden_evidence=hidden_evidence)

    def predict_next(self, data: Any, *, hidden_evidence: bool = False) -> dict[str, np.ndarray]:
        """``{observed name: (T, cardinality)}``: row t the distribution of the variable at t given
        the rows before t of its run and the root variables at t (first row: initial slice).
        Roots are one-hot on their given value. See :func:`dbnlab.inference.exact.predict_next`
        for the structures it sums out exactly."""
        from dbnlab.inference import exact

        return exact.predict_next(self, data, hidden_evidence=hidden_evidence)

    # ------------------------------------------------------------------ learning (delegations)
    def fit(
        self,
        data: Any,
        method: str = "exact",
        *,
        max_iter: int = 100,
        tol: float = 1e-4,
        n_init: int = 1,
        init: str = "random",
        pseudo_count: float = 1.0,
        prior: str = "uniform",
        rng: np.random.Generator | None = None,
        n_particles: int = 1000,
        progress: bool = False,
    ) -> DBN:
        """Learn the CPDs from ``data`` in place and return ``self``.

        ``method="exact"``: EM over the joint hidden state (:mod:`dbnlab.learning.em`), or
        counting MLE when the model has no hidden variable. ``method="particle"``: the paper's
        particle EM (:mod:`dbnlab.learning.particle_em`). ``init="random"`` draws the starting
        CPDs from ``rng``; ``init="model"`` starts the first restart from the current CPDs.
        ``prior``: ``"uniform"`` or ``"backoff"`` Dirichlet pseudo-counts
        (:func:`dbnlab.learning.em.backoff_weights`; exact EM and counting only).
        Sets ``log_likelihood_history_``, ``n_iter_``, ``converged_``, ``confidence_counts_``.

        EM maximises the log-likelihood plus the log-prior of the ``pseudo_count`` Dirichlet
        (a MAP estimate): that objective never falls between iterations, but the plain
        log-likelihood of ``log_likelihood_history_`` may dip by a little while the prior pulls
        rare rows; with ``pseudo_count=0`` (maximum likelihood) it never falls either.
        """
        from dbnlab.errors import ParameterError

        if method == "exact":
            from dbnlab.learning import em

            return em.fit_em(
                self, data, max_iter=max_iter, tol=tol, n_init=n_init, init=init,
                pseudo_count=pseudo_count, prior=prior, rng=rng, progress=progress,
            )
        if method == "particle":
            from dbnlab.learning import particle_em

            if prior != "uniform":
                raise ParameterError(f"prior={prior!r} is available for method='exact' only; particle EM uses 'uniform'")
            if n_init != 1:
                raise ParameterError(f"n_init={n_init!r} is available for method='exact' only; particle EM "
                                     "runs one start")
            return particle_em.fit_particle_em(
                self, data, n_particles=n_particles, max_iter=max_iter, tol=tol,
                pseudo_count=pseudo_count, rng=rng, progress=progress, init=init,
            )
        raise ParameterError(f"method must be 'exact' or 'particle', got {method!r}")

    # ------------------------------------------------------------------ files and sampling
    def save(self, path: Any) -> None:
        """Write the model to one file (a zip of ``model.json`` and ``.npy`` arrays), atomically.

        ``metadata`` is stored as JSON: it must be JSON-serialisable, and it reads back as JSON
        does (dictionary keys as strings, tuples as lists; a NaN as JSON's ``NaN`` extension)."""
        from dbnlab.model import io

        io.save(self, path)

    @classmethod
    def load(cls, path: Any) -> DBN:
        """Read a model written by :meth:`save` (``ModelError`` if truncated, foreign or edited
        into an invalid model)."""
        from dbnlab.model import io

        return io.load(path)

    def sample(
        self, lengths: Any, *, rng: np.random.Generator, roots: Any = None,
        include_hidden: bool = False,
    ) -> Any:
        """Sample runs as a DataFrame of state names with a ``run`` column (see
        :func:`dbnlab.model.sampling.sample`)."""
        from dbnlab.model import sampling

        return sampling.sample(self, lengths, rng=rng, roots=roots, include_hidden=include_hidden)

    @classmethod
    def from_pgmpy(cls, dbn: Any, hidden: Iterable[str] = ()) -> DBN:
        """A model from a pgmpy ``DynamicBayesianNetwork`` with its ``TabularCPD``s."""
        from dbnlab.model import pgmpy_io

        return pgmpy_io.from_pgmpy(dbn, hidden=hidden)

    def to_pgmpy(self) -> Any:
        """The model as a pgmpy ``DynamicBayesianNetwork`` (hidden set: ``self.hidden``)."""
        from dbnlab.model import pgmpy_io

        return pgmpy_io.to_pgmpy(self)

    def to_pyagrum(self, n_steps: int) -> Any:
        """The model unrolled over ``n_steps`` steps as a ``pyagrum.BayesNet``, node ``"x#t"``
        for variable ``x`` at step ``t`` (:mod:`dbnlab.model.pyagrum_io`: an exact-inference
        peer for small models; pyAgrum comes with the ``dev`` extra)."""
        from dbnlab.model import pyagrum_io

        return pyagrum_io.unroll(self, n_steps)

    # ------------------------------------------------------------------ description
    def summary(self) -> str:
        lines = [f"DBN with {len(self.variables)} variables ({len(self.hidden)} hidden), "
                 f"{self.n_parameters} free parameters"]
        for n in self.order:
            v = self.variable(n)
            pa = ", ".join(self._parent_labels(n, "transition")) or "-"
            lines.append(f"  {'*' if v.hidden else ' '} {n} [{v.cardinality}] <- {pa}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (
            f"DBN({len(self.variables)} variables, hidden={list(self.hidden)}, "
            f"{self.n_parameters} parameters)"
        )

    def same_structure(self, other: DBN) -> bool:
        return (
            self.variables == other.variables
            and self.parents == other.parents
            and self.initial_parents == other.initial_parents
        )


def _deepcopy_json(obj: Any) -> Any:
    import copy

    return copy.deepcopy(obj)
