"""pgmpy ``DynamicBayesianNetwork`` in and out.

pgmpy holds a two-slice network: nodes ``(name, 0)`` and ``(name, 1)``, intra-slice edges
mirrored in both slices, and ``TabularCPD``s for both slices (slice 0 = dbnlab's initial slice,
slice 1 = the transition slice, whose parents ``(p, 0)`` are lag 1 and ``(p, 1)`` lag 0).

Defects of pgmpy 1.1.2 handled here: a CPD's parents are read in ``cpd.variables[1:]`` order
(``get_parents``/``get_evidence`` order differently); ``DynamicBayesianNetwork.get_cpds()``
without arguments fails when a node lacks a CPD, so ``dbn.cpds`` is read; ``dbn.latents`` is
never assigned (it creates bogus nodes): the hidden set is an argument of :func:`from_pgmpy`;
state names of an evidence variable inside a child's CPD may be pgmpy's default integers, so
every variable's states come from its own CPD.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np

from dbnlab.errors import ModelError

if TYPE_CHECKING:
    from dbnlab.model.dbn import DBN


def _node(n: Any) -> tuple[str, int]:
    t = tuple(n)
    return str(t[0]), int(t[1])


def from_pgmpy(dbn: Any, hidden: Iterable[str] = ()) -> DBN:
    """A :class:`~dbnlab.model.dbn.DBN` from a pgmpy ``DynamicBayesianNetwork``.

    Variables come in the order of pgmpy's slice-0 nodes. A variable without a slice-1 CPD and
    without parents in slice 0 of the transition keeps its slice-0 CPD for the transition.
    """
    from dbnlab.model.dbn import DBN, Variable

    try:
        slice0 = [_node(n) for n in dbn.get_slice_nodes(0)]
        cpds = list(dbn.cpds)
    except AttributeError:
        raise ModelError(
            f"expected a pgmpy DynamicBayesianNetwork, got {type(dbn).__name__}"
        ) from None
    names = [n for n, _ in slice0]
    hidden = list(hidden)
    unknown = [h for h in hidden if h not in names]
    if unknown:
        raise ModelError(f"hidden variable(s) {unknown} are not in the pgmpy network ({names})")
    by_node: dict[tuple[str, int], Any] = {}
    for cpd in cpds:
        by_node[_node(cpd.variable)] = cpd
    states: dict[str, tuple[str, ...]] = {}
    for n in names:
        cpd = by_node.get((n, 0)) or by_node.get((n, 1))
        if cpd is None:
            raise ModelError(f"pgmpy network has no CPD for {n!r}")
        sn = cpd.state_names.get(cpd.variable) if cpd.state_names else None
        card = int(cpd.cardinality[0])
        states[n] = tuple(str(s) for s in sn) if sn else tuple(str(i) for i in range(card))
    parents: dict[str, list[tuple[str, int]]] = {}
    initial_parents: dict[str, list[str]] = {}
    transition: dict[str, np.ndarray] = {}
    initial: dict[str, np.ndarray] = {}
    for n in names:
        c0 = by_node.get((n, 0))
        c1 = by_node.get((n, 1))
        if c0 is None:
            raise ModelError(f"pgmpy network has no slice-0 CPD for {n!r}")
        ev0 = [_node(v) for v in c0.variables[1:]]
        if any(t != 0 for _, t in ev0):
            raise ModelError(f"slice-0 CPD of {n!r} has parents outside slice 0: {ev0}")
        initial_parents[n] = [p for p, _ in ev0]
        initial[n] = _values(c0, n)
        if c1 is None:
            parents[n] = [(p, 0) for p in initial_parents[n]]
            transition[n] = initial[n]
            continue
        ev1 = [_node(v) for v in c1.variables[1:]]
        parents[n] = [(p, 1 - t) for p, t in ev1]
        transition[n] = _values(c1, n)
    variables = [Variable(n, states[n], n in hidden) for n in names]
    return DBN(variables, parents, initial_parents, transition, initial)


def _values(cpd: Any, name: str) -> np.ndarray:
    """pgmpy's ``(card, *evidence_cards)`` values as dbnlab's ``(*parent_cards, card)``."""
    vals = np.asarray(cpd.values, dtype=float)
    card = [int(c) for c in cpd.cardinality]
    vals = vals.reshape(card)
    return np.moveaxis(vals, 0, -1)


def to_pgmpy(model: DBN) -> Any:
    """The model as a pgmpy ``DynamicBayesianNetwork`` with ``TabularCPD``s for both slices.

    pgmpy mirrors intra-slice edges into both slices, so the initial slice's parents must be the
    transition slice's lag-0 parents (dbnlab's default); otherwise :class:`ModelError`.
    """
    from pgmpy.factors.discrete import TabularCPD
    from pgmpy.models import DynamicBayesianNetwork

    for n in model.names:
        lag0 = [p for p, lag in model.parents[n] if lag == 0]
        if sorted(lag0) != sorted(model.initial_parents[n]):
            raise ModelError(
                f"pgmpy needs the initial slice's parents of {n!r} ({list(model.initial_parents[n])})"
                f" to be its lag-0 transition parents ({lag0})"
            )
    dbn = DynamicBayesianNetwork()
    for n in model.names:
        dbn.add_node(n)
    edges = []
    for n in model.names:
        for p, lag in model.parents[n]:
            edges.append(((p, 0), (n, 0)) if lag == 0 else ((p, 0), (n, 1)))
    dbn.add_edges_from(edges)
    cpds = []
    for n in model.names:
        card = model.cardinality(n)
        for t, refs, table in (
            (0, [(p, 0) for p in model.initial_parents[n]], model.initial[n]),
            (1, [(p, 1 - lag) for p, lag in model.parents[n]], model.transition[n]),
        ):
            ev_card = [model.cardinality(p) for p, _ in refs]
            values = np.moveaxis(table, -1, 0).reshape(card, -1)
            state_names = {(n, t): list(model.states(n))}
            state_names.update({(p, s): list(model.states(p)) for p, s in refs})
            cpds.append(TabularCPD((n, t), card, values, evidence=refs or None,
                                   evidence_card=ev_card or None, state_names=state_names))
    dbn.add_cpds(*cpds)
    return dbn
