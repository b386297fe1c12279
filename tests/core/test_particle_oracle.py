"""Brute-force oracle and tiny models for the particle tests (enumerates every hidden sequence)."""

from __future__ import annotations

import itertools

import numpy as np

from dbnlab.model.dbn import DBN, Variable


def tiny_model(seed: int = 0, concentration: float = 1.0) -> DBN:
    """U root (2), H hidden (3) <- H[t-1], U; Y1 (2) <- H, Y1[t-1]; Y2 (3) <- H, U;
    Y3 (2) <- H[t-1]."""
    variables = [
        Variable.with_cardinality("U", 2),
        Variable.with_cardinality("H", 3, hidden=True),
        Variable.with_cardinality("Y1", 2),
        Variable.with_cardinality("Y2", 3),
        Variable.with_cardinality("Y3", 2),
    ]
    parents = {
        "H": [("H", 1), ("U", 0)],
        "Y1": [("H", 0), ("Y1", 1)],
        "Y2": [("H", 0), ("U", 0)],
        "Y3": [("H", 1)],
    }
    return DBN.random(variables, parents, rng=np.random.default_rng(seed),
                      concentration=concentration)


def two_hidden_model(seed: int = 0) -> DBN:
    """A (2) hidden <- A[t-1]; B (2) hidden <- B[t-1], A; Y (3) <- A, B; Z (2) <- B, Z[t-1]."""
    variables = [
        Variable.with_cardinality("A", 2, hidden=True),
        Variable.with_cardinality("B", 2, hidden=True),
        Variable.with_cardinality("Y", 3),
        Variable.with_cardinality("Z", 2),
    ]
    parents = {"A": [("A", 1)], "B": [("B", 1), ("A", 0)], "Y": [("A", 0), ("B", 0)],
               "Z": [("B", 0), ("Z", 1)]}
    return DBN.random(variables, parents, rng=np.random.default_rng(seed))


def sample_runs(model: DBN, lengths, *, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Complete samples ``(T, n_vars)`` of every run, and the run starts and lengths."""
    idx = {n: i for i, n in enumerate(model.names)}
    rows = []
    for length in lengths:
        run = np.zeros((length, len(model.names)), dtype=np.int64)
        for t in range(length):
            order = model.initial_order if t == 0 else model.order
            for name in order:
                if t == 0:
                    pa = tuple(run[t, idx[p]] for p in model.initial_parents[name])
                    probs = model.initial[name][pa]
                else:
                    pa = tuple(run[t - lag, idx[p]] for p, lag in model.parents[name])
                    probs = model.transition[name][pa]
                run[t, idx[name]] = rng.choice(len(probs), p=probs)
        rows.append(run)
    lengths = np.asarray(lengths, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    return np.concatenate(rows), starts, lengths


def joint_log_prob(model: DBN, run: np.ndarray) -> float:
    idx = {n: i for i, n in enumerate(model.names)}
    total = 0.0
    for t in range(run.shape[0]):
        for name in model.names:
            if t == 0:
                pa = tuple(run[t, idx[p]] for p in model.initial_parents[name])
                p = model.initial[name][pa + (run[t, idx[name]],)]
            else:
                pa = tuple(run[t - lag, idx[p]] for p, lag in model.parents[name])
                p = model.transition[name][pa + (run[t, idx[name]],)]
            total += np.log(p) if p > 0 else -np.inf
    return total


def brute_force(model: DBN, run: np.ndarray) -> tuple[float, dict[str, np.ndarray], np.ndarray]:
    """Exact log P(observed), filtering marginals ``{hidden: (T, card)}`` and the per-prefix
    log-likelihoods ``(T,)`` of one run with ``-1`` = unobserved, by enumeration."""
    cards = [model.cardinality(n) for n in model.names]
    length = run.shape[0]
    free = [(t, j) for t in range(length) for j in range(len(cards)) if run[t, j] < 0]
    marg = {h: np.zeros((length, model.cardinality(h))) for h in model.hidden}
    prefix = np.zeros(length)
    for t_end in range(length):
        sub = run[: t_end + 1].copy()
        fr = [(t, j) for t, j in free if t <= t_end]
        logps, assigns = [], []
        for combo in itertools.product(*[range(cards[j]) for _, j in fr]):
            full = sub.copy()
            for (t, j), v in zip(fr, combo):
                full[t, j] = v
            logps.append(joint_log_prob(model, full))
            assigns.append(full[t_end])
        logps = np.array(logps)
        m = logps.max()
        p = np.exp(logps - m)
        prefix[t_end] = m + np.log(p.sum())
        p /= p.sum()
        for h in model.hidden:
            j = model.index(h)
            for w, a in zip(p, assigns):
                marg[h][t_end, a[j]] += w
    return float(prefix[-1]), marg, prefix


def test_oracle_is_consistent():
    model = tiny_model(1)
    values, _, _ = sample_runs(model, [4], rng=np.random.default_rng(0))
    # fully observed: the oracle's log-likelihood is the joint log-probability
    assert np.isclose(brute_force(model, values)[0], joint_log_prob(model, values))
    hidden = values.copy()
    hidden[:, model.index("H")] = -1
    ll, marg, prefix = brute_force(model, hidden)
    np.testing.assert_allclose(marg["H"].sum(axis=1), 1.0)
    assert np.all(np.diff(prefix) <= 1e-12) and np.isclose(prefix[-1], ll)
    # summing the joint over the hidden sequences by hand
    total = -np.inf
    for h in itertools.product(range(3), repeat=4):
        full = values.copy()
        full[:, model.index("H")] = h
        total = np.logaddexp(total, joint_log_prob(model, full))
    assert np.isclose(total, ll)
