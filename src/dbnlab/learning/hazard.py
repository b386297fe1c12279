"""Recalibrating the failure hazard on runs that hold their parameters.

The training runs change the parameters every 2-10 s (the paper's learning phase); the decision
layer compares candidates that it projects *held*. What a parameter set does to the risk of
failure builds up while it is held -- the robot's situation is what the last seconds of control
made of it -- so a hazard learned on random-schedule runs blends each set's effect with the
sets before it. On the train maps, over 32 navigations each, the fastest safe static set failed
3 times and a set that differs only in its top speed 26 times; the learned hazard forecast about
20 failures for both.

:func:`fit_hazard_correction` fits, on runs that each hold one parameter set (the ``random-static``
schedule of :mod:`dbnlab.navigation.schedules` on the train maps), a correction to the model's
one-step failure log-odds: a logistic regression whose offset is the model's own log-odds
(exact filtering, :meth:`~dbnlab.model.dbn.DBN.predict_next`), with one term per state of each
controllable parent of the status variable and one per pair of states of two of them, L2
penalised. Only the steps where the mission was still under way and went on or failed count; the
log-odds are those of failing rather than going on.

:func:`apply_hazard_correction` folds it into the status CPD: in the rows whose previous status is
still under way, the failure's share of the (failure + going on) mass gets the correction added to
its log-odds; every other probability is kept. The model stays a plain tabular DBN, and its
metadata records the correction (``metadata["hazard_correction"]``). When every parent of the
status is observed or a root (``direct-hazard``), the corrected table gives exactly the fitted
probabilities; otherwise the correction is applied row by row and the fit is an approximation.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

import numpy as np
import pandas as pd

from dbnlab.errors import DataError, ModelError, ParameterError
from dbnlab.model.data import RUN_COLUMN
from dbnlab.model.dbn import DBN

STATUS = "mission_status"
FAILURE = "fail"
GOING_ON = "normal"
UNDER_WAY = ("begin", "normal")
DEFAULT_PENALTY = 10.0
"""L2 penalty on the correction terms. Fitted on 480 random-static navigations of the train
maps and scored on others (negative values: log-likelihood of the failures, nats): with 1.0 the
pairs overfit (-265.8 on 120 more random-static navigations, against -258.1 uncorrected; -405.5
on 6 static sets x 32 navigations, against -416.2); 10.0 keeps the first (-258.3) and gains on
the second (-406.7); 30.0 gives -255.9 and -408.9."""


@dataclasses.dataclass(frozen=True)
class HazardCorrection:
    """Additive log-odds terms of the failure hazard, per block of controllable parents.

    ``blocks``: tuples of control names (one name: a main term; two: a pair); ``terms``: per
    block, an array over the joint states of its controls (C order). ``n_rows`` / ``n_failures``:
    the steps and failures fitted; ``nll_before`` / ``nll_after``: their negative Bernoulli
    log-likelihood without / with the correction (the penalty left out)."""

    blocks: tuple[tuple[str, ...], ...]
    terms: tuple[np.ndarray, ...]
    penalty: float
    n_runs: int
    n_rows: int
    n_failures: int
    nll_before: float
    nll_after: float

    def log_odds(self, states: dict[str, np.ndarray], cards: dict[str, int]) -> np.ndarray:
        """The correction for arrays of control state indices (broadcast together)."""
        out = 0.0
        for block, term in zip(self.blocks, self.terms):
            out = out + term[_joint_index(block, states, cards)]
        return np.asarray(out, dtype=float)

    def to_json(self) -> dict[str, Any]:
        return {"blocks": [list(b) for b in self.blocks], "terms": [t.tolist() for t in self.terms],
                "penalty": self.penalty, "n_runs": self.n_runs, "n_rows": self.n_rows,
                "n_failures": self.n_failures, "nll_before": self.nll_before, "nll_after": self.nll_after}

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> HazardCorrection:
        return cls(tuple(tuple(b) for b in obj["blocks"]), tuple(np.asarray(t, dtype=float) for t in obj["terms"]),
                   float(obj["penalty"]), int(obj["n_runs"]), int(obj["n_rows"]), int(obj["n_failures"]),
                   float(obj["nll_before"]), float(obj["nll_after"]))


def _joint_index(block: tuple[str, ...], states: dict[str, Any], cards: dict[str, int]) -> Any:
    """C-order index of the joint state of the controls ``block`` (arrays broadcast together)."""
    flat: Any = 0
    for name in block:
        flat = flat * cards[name] + np.asarray(states[name])
    return flat


def controllable_parents(model: DBN) -> tuple[str, ...]:
    """The root variables among the status variable's same-slice parents: what a correction can
    read (empty when the model has no such status variable or none)."""
    if STATUS not in model.names:
        return ()
    roots = set(model.roots)
    return tuple(p for p, lag in model.parents[STATUS] if lag == 0 and p in roots)


def _controls(model: DBN) -> tuple[str, ...]:
    """:func:`controllable_parents`, or :class:`ModelError` when the model cannot be corrected."""
    if STATUS not in model.names:
        raise ModelError(f"the model has no {STATUS!r} variable: no failure hazard to correct")
    states = model.states(STATUS)
    missing = [s for s in (FAILURE, GOING_ON, *UNDER_WAY) if s not in states]
    if missing:
        raise ModelError(f"{STATUS!r} has states {list(states)}; the hazard correction needs {missing}")
    if (STATUS, 1) not in model.parents[STATUS]:
        raise ModelError(f"{STATUS!r} does not read its previous value: which rows are under way is unknown")
    controls = controllable_parents(model)
    if not controls:
        raise ModelError(f"{STATUS!r} has no controllable parent: there is nothing to correct")
    return controls


def _scored_steps(model: DBN, data: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """``(offset, failed, control states)`` over the steps under way that went on or failed:
    the model's log-odds of failing rather than going on, whether it failed, the controls."""
    from dbnlab.model.data import encode, previous_codes

    if RUN_COLUMN not in data.columns:
        raise DataError(f"the correction runs need a {RUN_COLUMN!r} column")
    if len(data) == 0:
        raise DataError("no rows to fit the hazard correction on")
    frame = data[[c for c in data.columns if c in model.observed] + [RUN_COLUMN]]
    enc = encode(model, frame)
    codes = enc.values
    status = codes[:, model.index(STATUS)]
    prev = previous_codes(status, enc.starts)
    states = model.states(STATUS)
    fail, going = states.index(FAILURE), states.index(GOING_ON)
    under_way = np.isin(prev, [states.index(u) for u in UNDER_WAY])
    keep = under_way & np.isin(status, [fail, going])
    pred = model.predict_next(frame)[STATUS]
    pf, pn = pred[keep, fail], pred[keep, going]
    q = np.clip(pf / np.maximum(pf + pn, 1e-300), 1e-12, 1 - 1e-12)
    controls = {c: codes[keep, model.index(c)] for c in _controls(model)}
    for c, v in controls.items():
        if np.any(v < 0):
            raise DataError(f"the correction runs miss values of the control {c!r}")
    return np.log(q) - np.log1p(-q), status[keep] == fail, controls


def fit_hazard_correction(model: DBN, data: pd.DataFrame, *, penalty: float = DEFAULT_PENALTY,
                          pairs: bool = True) -> HazardCorrection:
    """Fit the correction (module docstring) on ``data``: discrete rows of runs that hold their
    parameters, with a ``run`` column. ``pairs``: also a term per pair of controls."""
    from scipy.optimize import minimize

    if not penalty > 0:
        raise ParameterError(f"penalty must be > 0, got {penalty}")
    controls = _controls(model)
    offset, failed, states = _scored_steps(model, data)
    if offset.size == 0:
        raise DataError("no step under way in the correction runs")
    cards = {c: model.cardinality(c) for c in controls}
    blocks: list[tuple[str, ...]] = [(c,) for c in controls]
    if pairs:
        blocks += list(itertools.combinations(controls, 2))
    sizes = [int(np.prod([cards[c] for c in b])) for b in blocks]
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    index = np.stack([start + _joint_index(b, states, cards) for b, start in zip(blocks, starts)], axis=1)
    y = failed.astype(float)
    n_terms = int(sum(sizes))

    def objective(beta: np.ndarray) -> tuple[float, np.ndarray]:
        z = offset + beta[index].sum(axis=1)
        nll = float(np.sum(np.logaddexp(0.0, z) - y * z))
        resid = 1.0 / (1.0 + np.exp(-z)) - y
        grad = np.bincount(index.ravel(), weights=np.repeat(resid, index.shape[1]), minlength=n_terms)
        return nll + 0.5 * penalty * float(beta @ beta), grad + penalty * beta

    res = minimize(objective, np.zeros(n_terms), jac=True, method="L-BFGS-B",
                   options={"maxiter": 1000, "gtol": 1e-8})
    beta = res.x
    nll0 = float(np.sum(np.logaddexp(0.0, offset) - y * offset))
    z = offset + beta[index].sum(axis=1)
    nll1 = float(np.sum(np.logaddexp(0.0, z) - y * z))
    terms = tuple(beta[s:s + n] for s, n in zip(starts, sizes))
    runs = data[RUN_COLUMN].nunique()
    return HazardCorrection(tuple(blocks), terms, float(penalty), int(runs), int(offset.size),
                            int(failed.sum()), nll0, nll1)


def apply_hazard_correction(model: DBN, correction: HazardCorrection) -> DBN:
    """A copy of ``model`` whose status CPD carries ``correction`` (module docstring)."""
    controls = _controls(model)
    unknown = sorted({c for b in correction.blocks for c in b} - set(controls))
    if unknown:
        raise ModelError(f"the correction reads {unknown}, which are not controllable parents of {STATUS!r}")
    out = model.copy()
    table = np.array(model.transition[STATUS], dtype=float)
    shape = table.shape[:-1]
    grids = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij", sparse=True)
    by_name = {p: g for (p, lag), g in zip(model.parents[STATUS], grids) if lag == 0}
    cards = {c: model.cardinality(c) for c in controls}
    corr = np.broadcast_to(correction.log_odds({c: by_name[c] for c in controls}, cards), shape)
    states = model.states(STATUS)
    fail, going = states.index(FAILURE), states.index(GOING_ON)
    self_axis = model.parents[STATUS].index((STATUS, 1))
    prev = np.broadcast_to(grids[self_axis], shape)
    live = np.isin(prev, [states.index(u) for u in UNDER_WAY])
    mass = table[..., fail] + table[..., going]
    q = np.clip(table[..., fail] / np.maximum(mass, 1e-300), 1e-300, 1.0)
    with np.errstate(divide="ignore"):
        logit = np.log(q) - np.log1p(-np.minimum(q, 1 - 1e-16))
    q_new = 1.0 / (1.0 + np.exp(-(logit + corr)))
    table[..., fail] = np.where(live, mass * q_new, table[..., fail])
    table[..., going] = np.where(live, mass - table[..., fail], table[..., going])
    out.transition[STATUS] = table
    out.metadata["hazard_correction"] = correction.to_json()
    return out


def correction_table(correction: HazardCorrection, model: DBN) -> pd.DataFrame:
    """One row per control and state: the main correction term (log-odds), for reports."""
    rows = []
    for block, term in zip(correction.blocks, correction.terms):
        if len(block) != 1:
            continue
        for state, value in zip(model.states(block[0]), term):
            rows.append({"control": block[0], "state": state, "log_odds": float(value),
                         "hazard_factor": float(np.exp(value))})
    return pd.DataFrame(rows)

