"""The structure of the navigation DBN, as data (paper §2.3, Figures 2-4).

Functional links between the four sets of :mod:`dbnlab.features.variables` (Figure 2):

- (a) the environment at t and t-1 acts on the robot and mission variables;
- (b) the parameters at t and t-1 act on the robot and mission variables;
- (c) every variable but the parameters depends on its own previous value (one variable to
  itself, not set to set);
- (d) the robot state acts on the perceived environment (at the next step: within a slice it
  would close a cycle with (a)).

As-is, (a)-(d) give every robot and mission variable 21 parents, tables of 7 x 10^13 entries in all: the
model does not fit in memory (§5.3). Two hidden variables (Figure 3) take the links over:
``hidden_env`` compresses the environment (3a), ``hidden_state`` abstracts robot state and mission
(3b). The paper's figures are not available and the text leaves two choices open; the variants
below build the alternatives:

``cause`` (default)
    ``hidden_env`` is a cause of the five environment variables:
    ``hidden_env[t] <- hidden_env[t-1], hidden_state[t-1]`` (c, d);
    ``E_i[t] <- hidden_env[t], E_i[t-1]`` (3a, c);
    ``hidden_state[t] <- hidden_state[t-1], hidden_env[t], P[t]`` (a, b, c);
    robot and mission ``X[t] <- hidden_state[t], X[t-1]`` (3b, c).
``summary``
    ``hidden_env`` summarises the environment variables, which are its parents:
    ``hidden_env[t] <- E_1..E_5[t], hidden_env[t-1]``; ``E_i[t] <- E_i[t-1], hidden_state[t-1]``
    (c, d); the rest as in ``cause``.
``cause-lag``
    as ``cause``, and ``hidden_state`` also takes ``hidden_env[t-1]``: the environment at both
    steps explicitly (Figure 2a's "value or change of value").
``cause-links``
    as ``cause-lag``, plus direct links between observed variables, each a physical dependence
    that the hidden state would otherwise have to carry (Figure 2b and the robot's kinematics):
    ``v[t] <- max_v[t]`` and ``w[t] <- max_w[t]`` (the caps in force); ``dw[t] <- w[t-1]``
    (how much the turn rate can still change); ``goal_delta[t] <- v[t-1]`` and
    ``mission_achieved[t] <- v[t-1]`` (the progress over a tick follows the speed at its
    start); ``mission_status[t] <- mission_achieved[t-1], max_v[t], strategy[t-1],
    security_distance[t]`` (arrival comes at the end of the path; an emergency stop comes with a
    high speed cap, in a low-safety ND situation, with a small security distance: the braking
    that ND leaves itself); ``adequacy[t] <- v[t-1]`` (the operator judges the speed). The
    links were chosen with :func:`dbnlab.experiments.screen.parent_screen` and held-out
    log-likelihoods of counting models on the paper-profile data; for ``mission_status`` the set
    that best predicts its rare ``end`` and ``fail`` transitions. They are not all the screen's
    first by accuracy: ``dv``, whose best is ``mission_status[t-1]``, gets none, and notebook 03
    prints each variable's best beside the links this variant adds.
``direct``
    as ``cause-links``, but ``hidden_state[t] <- hidden_state[t-1], hidden_env[t],
    hidden_env[t-1]`` only: the parameters act through direct links, with two more so that each
    of the five acts on something (``v[t] <- linearity[t]``: ND's speed law
    ``v = v_max c cos(θ)^k``; ``mission_achieved[t] <- size_growing[t]``: the robot's grown size
    decides which passages it takes). With the five parameters among its parents,
    ``hidden_state``'s transition table has 576 parameter configurations per row of hidden
    states; 120 runs cannot learn it, its rows stay near the prior, and the hidden state
    forgets between steps. Without them it carries memory.
``direct-sparse``
    as ``direct``, with only the parameter links that held-out data supports:
    ``v[t] <- max_v[t]``, ``w[t] <- max_w[t]`` and
    ``mission_status[t] <- mission_achieved[t-1], max_v[t], v[t-1]`` (arrival at the end of
    the path; an emergency stop comes with a high speed cap and a high speed, whose braking
    distance the monitor checks), the other observed links as in ``cause-links``. On the paper-profile
    data, 10-fold held-out log-likelihoods of counting models (run folds, Dirichlet smoothing
    towards the marginal) put every other parameter link below the same model without it:
    ``mission_achieved <- size_growing`` (-2559 against -2255 nats), ``v <- linearity``
    (-1859 against -1840); and ``direct``'s ``mission_status`` parents (with ``strategy[t-1]``
    and ``security_distance[t]``) at -1085 nats against -803 for these three, on the transitions
    out of ``begin`` and ``normal`` (86 failures in 120 runs cannot fill their 6 times larger
    table). ``size_growing``, ``security_distance`` and ``linearity`` act on nothing: the model
    cannot tell their levels apart, and the decision layer keeps them where they are
    (:func:`dbnlab.decision.ddn.choose`).
``direct-hazard``
    as ``direct-sparse``, with a better model of the failures, the outcome the decision layer
    weighs most: ``mission_status`` leaves the hidden state for a *pooled* CPD
    (:mod:`dbnlab.learning.pooled`: a logistic model, additive in its parents) on
    ``mission_status[t-1]``, ``mission_achieved[t-1]``, ``max_v[t]``, ``v[t-1]``,
    ``cluttering[t-1]``, ``strategy[t-1]``, ``obstacle_distance[t-1]``, ``adequacy[t-1]``,
    ``size_growing[t]`` and ``security_distance[t]``: the situation the robot was in, what the
    operator last said of it, and the parameters that change its risk. A free table over these
    parents has 3 x 10^6 rows for 182 failures in 240 runs; the pooled one has 43 terms per
    child value and previous status. Before ``obstacle_distance``
    joined them, held out on the transitions out of ``begin`` and ``normal`` (10 run folds,
    the paper-profile data of 120 runs): -650 nats for a logistic model on these
    parents (the same with ``linearity[t]``, which is left out: it would triple the candidates
    the decision layer projects), against -803 for ``direct-sparse``'s counting table. Its
    real test is calibration on runs the random schedule never produced: over 24 hand-tuned
    navigations of the train maps (1 failure) the ``direct-sparse`` model's one-step failure
    probabilities add up to 11.4 expected failures, this one's to 4.4; over 24 navigations of
    the fastest safe static set (6 failures), 39.2 against 15.9. With ``direct-sparse``'s
    hazard the decision layer could not tell a safe fast set from a risky one and kept the
    hand-tuned speed. ``obstacle_distance[t-1]`` joined the parents later, on the 240 runs of
    the paper profile: with it the held-out log-likelihood of the transitions out of ``begin``
    and ``normal`` (a logistic model on the parents, 10 run folds) rises from -1858.8 to
    -1785.1 nats, mostly on arrivals; and on the train maps the efficient behaviour drove
    4.8 s faster at the same success (3 seeds x 48 navigations: 95 % in 40.5 s against 95 %
    in 45.3 s; hand-tuned 100 % in 49.8 s). ``adequacy[t-1]``, the operator's last label,
    joined them last. It says where the robot is more than how it drives: at the same speed a
    step after *good* fails more often than one after *aggressive* (top speed quartile: 3.2 %
    against 2.2 %), as the operator calls the robot aggressive where people are and most
    emergency stops come in clutter, with nobody about; after *shy* (slow with a clear way,
    mostly at the start) almost nothing fails (3 of 1,010 steps). Held out as above, it is the
    best single extra parent: -1170.2 nats without it, -1073.4 with it; ``obstacle_angle[t-1]``
    (+22.4), ``segments[t-1]`` (+21.8) and ``dv[t-1]`` (+21.2) follow, but each would multiply
    the table (3.9 x 10^6 entries, 1.2 x 10^7 with the label) by 3 to 5. Through the label the
    speed cap reaches the hazard a second way (``max_v`` -> ``v`` -> ``adequacy``). Efficient
    behaviour, on the train maps (24 navigations) and on 8 fresh maps of the generator
    (``dbnlab maps --n 8 --seed 777``, 2 x 32 navigations; the test maps stay unseen): without the
    label 83 % success in 38.9 s, with it 92 % in 41.1 s (each at the discount of its
    choice, 0.98 and 0.97; the report's own model, learned by notebook 04, 86 % of 56
    of them in 41 s); hand-tuned on the fresh maps 90.6 % in 50.1 s. The same with
    ``obstacle_angle`` for ``strategy`` and ``obstacle_distance`` (a smaller table) drove faster
    and failed more (78 % of the fresh-map navigations in 35.4 s).
    ``strategy[t] <- size_growing[t]`` was measured and left out too. The grown size sends ND
    from HSGR (0.5 % of the steps out of ``normal`` fail at the next) to HSNR (3.8 %): at
    0.25 m 44 % of the steps are in HSGR, at 0 m 83 %. Without the link the projection sees
    only the hazard's direct term. From the start of a navigation, by size growing 0 / 0.08 /
    0.16 / 0.25 m, this model projects 58 / 67 / 63 / 67 % failure, the link 46 / 60 / 64 /
    74 %, and the static sweep measured 35 / 50 / 54 / 59 %. With the link efficient kept size
    growing at 0 in 99.7 % of its decisions and drove like the best static set: on the train
    maps 23 of 24 in 35.5 s (this model: 23 of 24 in 43.3 s), on the fresh maps of seed 777
    25 of 32 in 34.2 s (this model: 32 of 32 in 44.4 s; hand-tuned 29 of 32 in 50.1 s), and
    at the discount 0.985 21 of 24 in 41.3 s and 28 of 32 in 39.9 s, with ``tie_z=1.5`` 22 of 24
    in 37.9 s and 27 of 32 in 36.4 s. The best static set itself succeeded there in 20 of 24
    (34.3 s) and 21 of 32 (32.1 s): the link drives about as fast and a little safer. With
    ``security_distance[t]`` as a second parent the smallest security distance looked safest,
    since ND's low-safety modes come with a large one.
    ``obstacle_distance[t] <- max_v[t-1]`` was measured and left out as well. It is the one
    parameter link the data support for the obstacle distance: 10 run folds, counting models of
    ``obstacle_distance[t]`` given its previous value, +41.2 nats held out with it, -31.6 with
    ``security_distance[t-1]`` instead. The projection then lets the speed cap move the robot's
    distance to obstacles, but efficient drove faster and failed more: on the train maps and three
    sets of 8 fresh maps (``dbnlab maps --n 8 --seed`` 777, 5151, 6262; 4 navigations per map,
    seeds 12, 31, 51, 62), 108 of 128 successes in 38.9 s, against 124 of 128 in 44.0 s without
    it (hand-tuned: 118 of 128 in 50.1 s).
``flat`` (:data:`FLAT`, not in :data:`VARIANTS`)
    no hidden variable, the links (a)-(d) as they are: only for the table sizes (§5.3), too large
    to build.

The parameters at t-1 (Figure 2b) reach the robot and mission through ``hidden_state[t-1]``;
giving them to ``hidden_state[t]`` directly would multiply its table by 576. Hidden
cardinalities are parameters (default 4 x 5 = 20 joint states, small for exact inference).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from dbnlab.errors import ModelError
from dbnlab.features import variables as V
from dbnlab.model.dbn import DBN, Variable

N_ENV: int = 4
"""Default cardinality of ``hidden_env``."""

N_STATE: int = 5
"""Default cardinality of ``hidden_state``."""

DEFAULT_VARIANT = "cause"


@dataclasses.dataclass(frozen=True)
class Variant:
    """One structure: how the hidden environment variable relates to the environment set
    (``"cause"``, ``"summary"`` or ``None`` for no hidden variables) and the lags of
    ``hidden_env`` among ``hidden_state``'s parents."""

    name: str
    env_role: str | None
    state_env_lags: tuple[int, ...]
    description: str
    links: tuple[tuple[str, str, int], ...] = ()
    """Extra observed parents ``(child, parent, lag)`` on top of the hidden-variable links."""
    state_params: bool = True
    """Whether ``hidden_state`` takes the five parameters as parents (``False``: they act
    through ``links`` only)."""
    observed_only: tuple[str, ...] = ()
    """Robot or mission variables that do not take ``hidden_state`` as a parent (their
    family is then fully observed)."""
    pooled: tuple[str, ...] = ()
    """Variables whose transition CPD is learned as a pooled log-linear model of its parents
    (:mod:`dbnlab.learning.pooled`) rather than one free row per parent configuration."""

    @property
    def hidden(self) -> bool:
        return self.env_role is not None


_CAUSE_LINKS: tuple[tuple[str, str, int], ...] = tuple(
    (c, p, lag) for c, refs in {
        "v": [("max_v", 0)], "w": [("max_w", 0)], "dw": [("w", 1)],
        "goal_delta": [("v", 1)], "mission_achieved": [("v", 1)],
        "mission_status": [("mission_achieved", 1), ("max_v", 0), ("strategy", 1),
                           ("security_distance", 0)],
        "adequacy": [("v", 1)],
    }.items() for p, lag in refs)

_SPARSE_LINKS: tuple[tuple[str, str, int], ...] = tuple(
    (c, p, lag) for c, refs in {
        "v": [("max_v", 0)], "w": [("max_w", 0)], "dw": [("w", 1)],
        "goal_delta": [("v", 1)], "mission_achieved": [("v", 1)],
        "mission_status": [("mission_achieved", 1), ("max_v", 0), ("v", 1)],
        "adequacy": [("v", 1)],
    }.items() for p, lag in refs)

_HAZARD_STATUS: tuple[tuple[str, str, int], ...] = (
    ("mission_status", "mission_achieved", 1), ("mission_status", "max_v", 0),
    ("mission_status", "v", 1), ("mission_status", "cluttering", 1),
    ("mission_status", "strategy", 1), ("mission_status", "size_growing", 0),
    ("mission_status", "security_distance", 0), ("mission_status", "obstacle_distance", 1),
    ("mission_status", "adequacy", 1),
)
_HAZARD_LINKS: tuple[tuple[str, str, int], ...] = (
    *(link for link in _SPARSE_LINKS if link[0] != "mission_status"),
    *_HAZARD_STATUS,
)

VARIANTS: dict[str, Variant] = {
    "cause": Variant("cause", "cause", (0,), "hidden environment causes the 5 environment variables"),
    "summary": Variant("summary", "summary", (0,), "hidden environment summarises the 5 environment variables"),
    "cause-lag": Variant("cause-lag", "cause", (0, 1), "as cause; hidden state also reads hidden_env[t-1]"),
    "cause-links": Variant("cause-links", "cause", (0, 1),
                           "as cause-lag, plus direct observed links (speed caps, progress, operator)",
                           links=_CAUSE_LINKS),
    "direct": Variant("direct", "cause", (0, 1),
                      "as cause-links, but the parameters act through direct links only",
                      links=(*_CAUSE_LINKS, ("v", "linearity", 0), ("mission_achieved", "size_growing", 0)),
                      state_params=False),
    "direct-sparse": Variant("direct-sparse", "cause", (0, 1),
                             "as direct, with only the parameter links that held-out data supports",
                             links=_SPARSE_LINKS, state_params=False),
    "direct-hazard": Variant("direct-hazard", "cause", (0, 1),
                             "as direct-sparse, with a pooled failure hazard on the situation and "
                             "the parameters",
                             links=_HAZARD_LINKS, state_params=False,
                             observed_only=("mission_status",), pooled=("mission_status",)),
}
"""The structure variants that can be built and learned, by name."""

FLAT = Variant("flat", None, (), "Figure 2 links without hidden variables (too large to build)")
"""The reference without hidden variables: only for :func:`table_sizes` / :func:`memory_comparison`."""

ALL_VARIANTS: dict[str, Variant] = {**VARIANTS, "flat": FLAT}

BUILDABLE: tuple[str, ...] = tuple(VARIANTS)


def variant(name: str) -> Variant:
    """The :class:`Variant` called ``name`` (``ModelError`` naming the known ones otherwise)."""
    try:
        return ALL_VARIANTS[name]
    except KeyError:
        raise ModelError(f"unknown structure variant {name!r}; known: {list(ALL_VARIANTS)}") from None


def parents(name: str = DEFAULT_VARIANT) -> dict[str, list[tuple[str, int]]]:
    """Transition-slice parents ``{variable: [(parent, lag), ...]}`` of a variant (hidden
    variables included for the hidden variants). The initial slice keeps the lag-0 parents."""
    var = variant(name)
    P, E, R, M = V.PARAMETERS, V.ENVIRONMENT, V.ROBOT, V.MISSION
    H_E, H_S = V.HIDDEN_ENV, V.HIDDEN_STATE
    pa: dict[str, list[tuple[str, int]]] = {p: [] for p in P}
    if var.env_role is None:
        for e in E:
            pa[e] = [(e, 1)] + [(r, 1) for r in R]
        for x in (*R, *M):
            pa[x] = ([(e, 0) for e in E] + [(e, 1) for e in E] + [(p, 0) for p in P]
                     + [(p, 1) for p in P] + [(x, 1)])
        return pa
    if var.env_role == "cause":
        pa[H_E] = [(H_E, 1), (H_S, 1)]
        for e in E:
            pa[e] = [(H_E, 0), (e, 1)]
    else:
        pa[H_E] = [(e, 0) for e in E] + [(H_E, 1)]
        for e in E:
            pa[e] = [(e, 1), (H_S, 1)]
    pa[H_S] = ([(H_S, 1)] + [(H_E, lag) for lag in var.state_env_lags]
               + ([(p, 0) for p in P] if var.state_params else []))
    for x in (*R, *M):
        pa[x] = ([] if x in var.observed_only else [(H_S, 0)]) + [(x, 1)]
    for child, parent, lag in var.links:
        pa[child].append((parent, lag))
    return pa


def _sorted_states(values: pd.Series) -> tuple[str, ...]:
    if isinstance(values.dtype, pd.CategoricalDtype):
        return tuple(str(c) for c in values.cat.categories)
    uniq = [str(u) for u in pd.unique(values.dropna())]

    def key(s: str) -> tuple[int, float, str]:
        try:
            return (0, float(s), s)
        except ValueError:
            return (1, 0.0, s)

    return tuple(sorted(uniq, key=key))


def default_states() -> dict[str, tuple[str, ...]]:
    """States used when no data is given: the simulator's parameter levels, 5 k-means states for
    the scalars, the fixed sets of the others."""
    from dbnlab.features.discretise import _level_name
    from dbnlab.navigation.params import PARAMETERS as LEVELS

    out: dict[str, tuple[str, ...]] = {}
    for v in V.VARIABLES:
        if v.states:
            out[v.name] = v.states
        elif v.kind == "levels":
            out[v.name] = tuple(_level_name(x) for x in LEVELS[v.name])
        else:
            out[v.name] = tuple(f"q{i}" for i in range(5))
    return out


def observed_states(states_from: Any = None) -> dict[str, tuple[str, ...]]:
    """The state names of the 19 observed variables from fitted discretisers
    (:class:`~dbnlab.features.discretise.Discretisers` or their JSON dict), a discrete dataset
    (categorical columns keep their category order; other columns sorted, numerically where
    possible), a mapping ``{name: states}``, or ``None`` (:func:`default_states`)."""
    from dbnlab.features.discretise import FORMAT, Discretisers

    if states_from is None:
        return default_states()
    if not isinstance(states_from, Discretisers) and isinstance(states_from, Mapping) \
            and states_from.get("format") == FORMAT:
        states_from = Discretisers.from_json(states_from)
    if isinstance(states_from, Discretisers):
        table = states_from.states
    elif isinstance(states_from, pd.DataFrame):
        table = {n: _sorted_states(states_from[n]) for n in V.OBSERVED if n in states_from.columns}
    elif isinstance(states_from, Mapping):
        table = {str(k): tuple(str(s) for s in v) for k, v in states_from.items()}
    else:
        raise ModelError(
            f"states_from must be Discretisers, a DataFrame, a mapping or None, got {type(states_from).__name__}"
        )
    missing = [n for n in V.OBSERVED if n not in table]
    if missing:
        raise ModelError(f"no states for observed variable(s) {missing}")
    empty = [n for n in V.OBSERVED if len(table[n]) == 0]
    if empty:
        raise ModelError(f"variable(s) {empty} have no states")
    return {n: tuple(table[n]) for n in V.OBSERVED}


def navigation_variables(states: Mapping[str, tuple[str, ...]], *, n_env: int = N_ENV,
                         n_state: int = N_STATE, hidden: bool = True) -> list[Variable]:
    """dbnlab :class:`~dbnlab.model.Variable` objects: the observed ones in model order, then
    the hidden ones (states ``e0..``, ``s0..``)."""
    for label, n in (("n_env", n_env), ("n_state", n_state)):
        if not isinstance(n, (int, np.integer)) or n < 1:
            raise ModelError(f"{label} must be a positive integer, got {n!r}")
    out = [Variable(n, states[n]) for n in V.OBSERVED]
    if hidden:
        out.append(Variable(V.HIDDEN_ENV, tuple(f"e{i}" for i in range(n_env)), hidden=True))
        out.append(Variable(V.HIDDEN_STATE, tuple(f"s{i}" for i in range(n_state)), hidden=True))
    return out


def table_sizes(name: str = DEFAULT_VARIANT, states_from: Any = None, *, n_env: int = N_ENV,
                n_state: int = N_STATE) -> dict[str, int]:
    """CPD entries per variable (transition + initial slice, exact integers), computed from the
    structure without allocating anything -- also for ``flat``."""
    var = variant(name)
    card = {n: len(s) for n, s in observed_states(states_from).items()}
    if var.hidden:
        card[V.HIDDEN_ENV], card[V.HIDDEN_STATE] = int(n_env), int(n_state)
    out: dict[str, int] = {}
    for child, refs in parents(name).items():
        trans = math.prod(card[p] for p, _ in refs) * card[child]
        init = math.prod(card[p] for p, lag in refs if lag == 0) * card[child]
        out[child] = trans + init
    return out


def memory_comparison(states_from: Any = None, *, n_env: int = N_ENV, n_state: int = N_STATE) -> pd.DataFrame:
    """§5.3's memory argument in numbers: one row per variant with the number of CPD entries, the
    largest table, float64 bytes, the joint hidden state, and the ratio to ``flat``."""
    rows = []
    flat_total = sum(table_sizes("flat", states_from).values())
    for name, var in ALL_VARIANTS.items():
        sizes = table_sizes(name, states_from, n_env=n_env, n_state=n_state)
        total = sum(sizes.values())
        biggest = max(sizes, key=lambda k: sizes[k])
        rows.append({
            "variant": name,
            "hidden": var.hidden,
            "joint_hidden_states": n_env * n_state if var.hidden else 0,
            "cpd_entries": total,
            "largest_table": biggest,
            "largest_entries": sizes[biggest],
            "float64_bytes": 8 * total,
            "fraction_of_flat": total / flat_total,
        })
    return pd.DataFrame(rows)


def navigation_model(
    name: str = DEFAULT_VARIANT,
    n_env: int = N_ENV,
    n_state: int = N_STATE,
    *,
    states_from: Any = None,
    rng: np.random.Generator | None = None,
    concentration: float = 1.0,
) -> DBN:
    """The navigation DBN of variant ``name`` (see the module docstring).

    ``states_from`` gives the observed state names (:func:`observed_states`); when it is a
    :class:`~dbnlab.features.discretise.Discretisers`, they are also stored in
    ``model.metadata["discretisers"]``. CPDs are uniform, or drawn from a symmetric
    Dirichlet(``concentration``) when ``rng`` is given (EM needs a non-symmetric start).
    ``model.metadata["structure"]`` records variant and hidden cardinalities. The ``flat``
    variant raises :class:`ModelError` with the size it would need.
    """
    from dbnlab.features.discretise import Discretisers

    var = variant(name)
    states = observed_states(states_from)
    if not var.hidden:
        total = sum(table_sizes(name, states).values())
        raise ModelError(
            f"variant {name!r} needs {total:.3g} CPD entries ({8 * total / 2**30:.3g} GiB of float64): "
            f"it cannot be built; use one of {list(BUILDABLE)}"
        )
    variables = navigation_variables(states, n_env=n_env, n_state=n_state)
    metadata: dict[str, Any] = {
        "structure": {"variant": name, "n_env": int(n_env), "n_state": int(n_state),
                      "description": var.description},
        "groups": {g: list(m) for g, m in V.GROUP_MEMBERS.items()},
    }
    if var.pooled:
        metadata["pooled_cpds"] = list(var.pooled)
    if isinstance(states_from, Discretisers):
        metadata["discretisers"] = states_from.to_dict()
    elif isinstance(states_from, Mapping) and "format" in states_from:
        metadata["discretisers"] = dict(states_from)
    pa = parents(name)
    if rng is None:
        return DBN(variables, pa, metadata=metadata)
    return DBN.random(variables, pa, rng=rng, concentration=concentration, metadata=metadata)


def structure_graph(name: str = DEFAULT_VARIANT):
    """The two-slice graph as a networkx ``DiGraph``: nodes ``(variable, slice)`` with slice 0 =
    t-1 and 1 = t, attributes ``group`` and ``hidden``; edges from each parent to its child in
    slice 1 (and the lag-0 edges inside slice 0)."""
    import networkx as nx

    g = nx.DiGraph()
    pa = parents(name)
    for n in pa:
        for s in (0, 1):
            g.add_node((n, s), group=V.group_of(n), hidden=n in V.HIDDEN, label=n)
    for child, refs in pa.items():
        for p, lag in refs:
            g.add_edge((p, 1 - lag), (child, 1), lag=lag)
            if lag == 0:
                g.add_edge((p, 0), (child, 0), lag=0)
    return g
