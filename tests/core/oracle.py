"""Brute-force enumeration over every hidden sequence (and every missing value) of tiny models.

Independent of dbnlab.inference: it evaluates the joint probability of complete assignments
straight from the CPD tensors and sums or maximises over all of them.
"""

from __future__ import annotations

import numpy as np

from dbnlab import DBN, Variable


def joint_logprob(model: DBN, full: np.ndarray) -> np.ndarray:
    """log P of complete assignments ``full (N, T, n_vars)`` of one run."""
    N, T, _ = full.shape
    with np.errstate(divide="ignore"):
        out = np.zeros(N)
        for n in model.names:
            j = model.index(n)
            idx0 = tuple(full[:, 0, model.index(p)] for p in model.initial_parents[n])
            out += np.log(model.initial[n][idx0 + (full[:, 0, j],)])
            for t in range(1, T):
                idx = tuple(full[:, t - lag, model.index(p)] for p, lag in model.parents[n])
                out += np.log(model.transition[n][idx + (full[:, t, j],)])
    return out


def completions(model: DBN, values: np.ndarray) -> np.ndarray:
    """Every complete assignment ``(N, T, n_vars)`` agreeing with ``values (T, n_vars)`` (-1 free)."""
    free = np.argwhere(values < 0)
    cards = [model.cardinality(model.names[v]) for _, v in free]
    grid = np.indices(cards).reshape(len(cards), -1).T if cards else np.zeros((1, 0), int)
    full = np.repeat(values[None], grid.shape[0], axis=0)
    for k, (t, v) in enumerate(free):
        full[:, t, v] = grid[:, k]
    return full


def _logsumexp(x: np.ndarray) -> float:
    m = np.max(x)
    if not np.isfinite(m):
        return float(m)
    return float(m + np.log(np.exp(x - m).sum()))


def log_likelihood(model: DBN, values: np.ndarray) -> float:
    full = completions(model, values)
    return _logsumexp(joint_logprob(model, full))


def hidden_marginal(model: DBN, values: np.ndarray, t: int, name: str) -> np.ndarray:
    """P(name_t | values) by enumeration."""
    full = completions(model, values)
    lp = joint_logprob(model, full)
    w = np.exp(lp - lp.max())
    card = model.cardinality(name)
    m = np.bincount(full[:, t, model.index(name)], weights=w, minlength=card)
    return m / m.sum()


def filter_marginals(model: DBN, values: np.ndarray) -> dict[str, np.ndarray]:
    T = values.shape[0]
    return {
        h: np.array([hidden_marginal(model, values[: t + 1], t, h) for t in range(T)])
        for h in model.hidden
    }


def smooth_marginals(model: DBN, values: np.ndarray) -> dict[str, np.ndarray]:
    T = values.shape[0]
    return {h: np.array([hidden_marginal(model, values, t, h) for t in range(T)])
            for h in model.hidden}


def viterbi_score(model: DBN, values: np.ndarray, hidden_path: np.ndarray | None = None):
    """max over hidden sequences of log P(hidden, observed) (missing observed summed out);
    with ``hidden_path (T, n_hidden)`` the score of that path instead."""
    T = values.shape[0]
    hid = [model.index(h) for h in model.hidden]
    obs_free = values.copy()
    cards = [model.cardinality(h) for h in model.hidden] * T
    grid = np.indices(cards).reshape(len(cards), -1).T.reshape(-1, T, len(hid))
    if hidden_path is not None:
        grid = hidden_path[None]
    best = -np.inf
    best_path = None
    for g in grid:
        v = obs_free.copy()
        v[:, hid] = g
        s = log_likelihood(model, v)
        if s > best:
            best, best_path = s, g
    return best, best_path


def expected_counts(model: DBN, values: np.ndarray) -> tuple[dict, dict]:
    """E-step by enumeration: ``(transition, initial)`` arrays shaped like the CPDs, the posterior
    expected number of times each entry is used in the run ``values`` (every free value summed
    over, so only for data whose missing values are all hidden variables)."""
    full = completions(model, values)
    lp = joint_logprob(model, full)
    w = np.exp(lp - lp.max())
    w /= w.sum()
    trans = {n: np.zeros(model.transition[n].shape) for n in model.names}
    init = {n: np.zeros(model.initial[n].shape) for n in model.names}
    for n in model.names:
        j = model.index(n)
        idx0 = tuple(full[:, 0, model.index(p)] for p in model.initial_parents[n])
        np.add.at(init[n], idx0 + (full[:, 0, j],), w)
        for t in range(1, values.shape[0]):
            idx = tuple(full[:, t - lag, model.index(p)] for p, lag in model.parents[n])
            np.add.at(trans[n], idx + (full[:, t, j],), w)
    return trans, init


def predict_next(model: DBN, values: np.ndarray) -> dict[str, np.ndarray]:
    """Row t: P(X_t | rows < t, roots at t), by enumeration over everything else."""
    T = values.shape[0]
    roots = set(model.roots)
    out = {}
    for x in model.observed:
        if x in roots:
            continue
        card = model.cardinality(x)
        rows = []
        for t in range(T):
            v = values[: t + 1].copy()
            for n in model.observed:
                if n not in roots:
                    v[t, model.index(n)] = -1
            logs = []
            for c in range(card):
                vc = v.copy()
                vc[t, model.index(x)] = c
                logs.append(log_likelihood(model, vc))
            logs = np.array(logs)
            p = np.exp(logs - logs.max())
            rows.append(p / p.sum())
        out[x] = np.array(rows)
    return out


def random_tiny_model(rng: np.random.Generator, *, intra_observed: bool = False) -> DBN:
    """Two hidden variables (2-3 and 2 states), a root input, three observed variables with
    parents drawn among the hidden variables at t and t-1, their own previous value, the root,
    and other observed variables at t-1 (at t too with ``intra_observed``)."""
    h1 = int(rng.integers(2, 4))
    variables = [
        Variable.with_cardinality("H1", h1, hidden=True),
        Variable.with_cardinality("H2", 2, hidden=True),
        Variable.with_cardinality("U", 2),
        Variable.with_cardinality("X1", int(rng.integers(2, 4))),
        Variable.with_cardinality("X2", int(rng.integers(2, 4))),
        Variable.with_cardinality("X3", 2),
    ]
    parents: dict[str, list] = {
        "H1": [("H1", 1), ("U", 0)],
        "H2": [("H2", 1)] + ([("H1", 0)] if rng.random() < 0.5 else [("H1", 1)]),
    }
    for i, x in enumerate(["X1", "X2", "X3"]):
        pool = [("H1", 0), ("H2", 0), ("H1", 1), ("H2", 1), (x, 1), ("U", 0)]
        pool += [(o, 1) for o in ["X1", "X2", "X3"] if o != x]
        if intra_observed:
            pool += [(o, 0) for o in ["X1", "X2", "X3"][:i]]
        k = int(rng.integers(1, 4))
        picks = rng.choice(len(pool), size=k, replace=False)
        ps = [pool[p] for p in picks]
        if not any(p in ("H1", "H2") for p, _ in ps):
            ps.append(("H1", 1) if i == 1 else ("H2", 0))
        parents[x] = ps
    return DBN.random(variables, parents, rng=rng)
