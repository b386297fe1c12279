"""A DBN unrolled into a pyAgrum ``BayesNet`` (an exact-inference peer for small models).

pyAgrum has no learning of a DBN with hidden variables and tied parameters, but its junction-tree
inference (``pyagrum.LazyPropagation``) on the unrolled network is exact: on a small model its
evidence probability, posteriors, joint family posteriors (an EM step's expected counts) and
most probable explanation are an independent check of :mod:`dbnlab.inference.exact` and
:mod:`dbnlab.learning.em` over runs far longer than brute-force enumeration can reach
(``tests/core/test_pyagrum.py``). Its messages are not scaled: once the evidence probability of
a run falls below about 1e-308 (some 700 nats) it reads as 0, and further on the posteriors
fail (``benchmarks/inference.py``), so keep the runs short.

The node of variable ``x`` at step ``t`` is named ``"x#t"`` (:func:`node_name`; its pyAgrum
description is ``x``, and it keeps ``x``'s state names). Step 0 takes the
initial CPDs (``model.initial`` over ``model.initial_parents``), every later step the transition
CPDs (``model.transition`` over ``model.parents``, a ``(p, lag)`` parent being node
``"p#(t - lag)"``). :func:`evidence` turns one run of a dataset into pyAgrum's evidence dictionary.
pyAgrum is an optional dependency (the ``dev`` extra).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from dbnlab.errors import ModelError, ParameterError

if TYPE_CHECKING:
    from dbnlab.model.dbn import DBN

SEPARATOR = "#"


def node_name(name: str, t: int) -> str:
    """The unrolled node of variable ``name`` at step ``t``."""
    return f"{name}{SEPARATOR}{int(t)}"


def _gum() -> Any:
    try:
        import pyagrum
    except ImportError:  # pragma: no cover - the dev extra installs it
        raise ModelError("to_pyagrum needs pyAgrum: pip install 'dbnlab[dev]' (or pyagrum)") from None
    return pyagrum


def _fill(cpt: Any, table: np.ndarray, axes: Sequence[str]) -> None:
    """Fill pyAgrum tensor ``cpt`` from ``table`` whose axes are the nodes ``axes`` (parents
    in order, the child last). pyAgrum's flat order has the first variable of its sequence (the
    child) varying fastest, so its array axes are the sequence reversed."""
    order = [v.name() for v in cpt.variablesSequence()][::-1]
    if sorted(order) != sorted(axes):
        raise ModelError(f"pyAgrum CPT over {order} cannot take a table over {list(axes)}")
    perm = [list(axes).index(n) for n in order]
    cpt.fillWith(np.ascontiguousarray(np.transpose(table, perm)).ravel())


def unroll(model: DBN, n_steps: int) -> Any:
    """``model`` unrolled over ``n_steps`` steps as a ``pyagrum.BayesNet`` (see the module
    docstring for the node names). Every variable keeps its state names."""
    gum = _gum()
    n_steps = int(n_steps)
    if n_steps < 1:
        raise ParameterError(f"n_steps must be >= 1, got {n_steps}")
    bn = gum.BayesNet("unrolled")
    for t in range(n_steps):
        for name in model.names:
            bn.add(gum.LabelizedVariable(node_name(name, t), name, list(model.states(name))))
    axes: dict[str, list[str]] = {}
    for t in range(n_steps):
        for name in model.names:
            if t == 0:
                pa = [node_name(p, 0) for p in model.initial_parents[name]]
            else:
                pa = [node_name(p, t - lag) for p, lag in model.parents[name]]
            if len(set(pa)) != len(pa):
                raise ModelError(f"{name!r} at step {t}: a parent node appears twice ({pa})")
            for p in pa:
                bn.addArc(p, node_name(name, t))
            axes[node_name(name, t)] = [*pa, node_name(name, t)]
    for t in range(n_steps):
        for name in model.names:
            node = node_name(name, t)
            table = model.initial[name] if t == 0 else model.transition[name]
            _fill(bn.cpt(node), np.asarray(table, dtype=float), axes[node])
    return bn


def evidence(model: DBN, run: Any, *, columns: Sequence[str] | None = None, until: int | None = None) -> dict[str, str]:
    """``{node: state}``: the hard evidence of one run (a DataFrame of the model's observed
    columns, rows in time order) on the network of :func:`unroll`; missing cells (NaN, None, NA)
    give no evidence. ``columns``: the variables to take (default: the model's observed ones
    present in ``run``); ``until``: only the rows before this step."""
    names = [c for c in (columns if columns is not None else model.observed) if c in run.columns]
    unknown = [c for c in names if c not in model.names]
    if unknown:
        raise ModelError(f"evidence columns {unknown} are not variables of the model")
    rows = len(run) if until is None else min(int(until), len(run))
    out: dict[str, str] = {}
    for name in names:
        states = model.states(name)
        col = run[name].to_numpy(dtype=object)[:rows]
        for t, value in enumerate(col):
            if pd.isna(value):
                continue
            if str(value) not in states:
                raise ModelError(f"evidence: {name!r} at step {t} is {value!r}, not one of {states}")
            out[node_name(name, t)] = str(value)
    return out
