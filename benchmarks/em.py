"""EM benchmarks: one JSON object per line, each with a "benchmark" key.

Run: ``.venv/bin/python benchmarks/em.py [--quick] [--seed S] [--only NAME ...]``

- ``em_exact``: seconds per exact EM iteration (E-step + M-step, data layout built once) on a
  paper-scale synthetic DBN — 19 observed variables of 3-6 values (5 roots), two hidden
  variables of 4 and 5 values, every non-root observed variable with its own previous value as a
  parent, 120 runs, ~7000 steps — against, in the same run, hmmlearn's Baum-Welch on a flat HMM
  with the same 20 hidden states and the 19 categorical features (a small subclass of its
  ``BaseHMM``). ``ratio = dbnlab_s / peer_s``.
- ``em_scale``: exact EM seconds per step (per row) for one run of T = 1e4, 1e5, 1e6 steps.
- ``em_particle``: seconds per particle EM iteration with 1000 particles per run on the same
  DBN and data, and (without ``--quick``) particle EM against exact EM from the same start.

Each benchmark line is one function ``bench_<name>(args) -> dict`` registered in ``BENCHMARKS``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import numpy as np
import pandas as pd

from dbnlab import DBN, Variable
from dbnlab.inference import exact
from dbnlab.learning.em import maximise

# ---------------------------------------------------------------------------- the synthetic DBN
ROOT_CARDS = (3, 3, 4, 4, 3)
ENV_CARDS = (3, 4, 5, 4, 6)
OTHER_CARDS = (4, 5, 3, 3, 5, 4, 4, 3, 4)  # robot (4) and mission (5)


def paper_scale_model(*, rng: np.random.Generator, n_env: int = 4, n_state: int = 5) -> DBN:
    """The navigation-shaped synthetic DBN (the ``cause`` structure of the paper's Figure 4):
    ``hidden_env[t] <- hidden_env[t-1], hidden_state[t-1]``; ``E_i[t] <- hidden_env[t],
    E_i[t-1]``; ``hidden_state[t] <- hidden_state[t-1], hidden_env[t], P_1..P_5[t]``;
    ``X[t] <- hidden_state[t], X[t-1]`` for the 9 robot and mission variables."""
    variables = [Variable.with_cardinality("hidden_env", n_env, hidden=True),
                 Variable.with_cardinality("hidden_state", n_state, hidden=True)]
    P = [f"P{i}" for i in range(len(ROOT_CARDS))]
    E = [f"E{i}" for i in range(len(ENV_CARDS))]
    X = [f"X{i}" for i in range(len(OTHER_CARDS))]
    variables += [Variable.with_cardinality(n, c) for n, c in zip(P, ROOT_CARDS)]
    variables += [Variable.with_cardinality(n, c) for n, c in zip(E, ENV_CARDS)]
    variables += [Variable.with_cardinality(n, c) for n, c in zip(X, OTHER_CARDS)]
    parents: dict[str, list[tuple[str, int]]] = {
        "hidden_env": [("hidden_env", 1), ("hidden_state", 1)],
        "hidden_state": [("hidden_state", 1), ("hidden_env", 0)] + [(p, 0) for p in P],
    }
    for e in E:
        parents[e] = [("hidden_env", 0), (e, 1)]
    for x in X:
        parents[x] = [("hidden_state", 0), (x, 1)]
    return DBN.random(variables, parents, rng=rng)


def paper_scale_data(model: DBN, *, rng: np.random.Generator, n_runs: int = 120,
                     total: int = 7000) -> pd.DataFrame:
    """``n_runs`` runs of random lengths summing to ``total``, sampled from ``model``; the
    roots change value at random times (as the paper's random parameter schedule)."""
    if total < 2 * n_runs:
        raise ValueError(f"total={total} rows cannot hold {n_runs} runs of at least 2 rows")
    # Every run gets 2 rows, the rest is split at random: lengths >= 2 summing to ``total``.
    spare = total - 2 * n_runs
    cuts = np.sort(rng.integers(0, spare + 1, size=n_runs - 1))
    lengths = 2 + np.diff(np.concatenate([[0], cuts, [spare]]))
    roots = {}
    for r in model.roots:
        card = model.cardinality(r)
        change = rng.random(int(lengths.sum())) < 0.1
        draws = rng.integers(0, card, size=int(lengths.sum()))
        idx = np.maximum.accumulate(np.where(change, np.arange(change.size), 0))
        roots[r] = draws[idx]
    return model.sample(lengths, rng=rng, roots=pd.DataFrame(roots))


# ---------------------------------------------------------------------------- the hmmlearn peer
def _multi_categorical_hmm():
    from hmmlearn.base import BaseHMM
    from sklearn.utils import check_random_state

    class MultiCategoricalHMM(BaseHMM):
        """A flat HMM whose emissions are several independent categorical features."""

        def __init__(self, n_components=1, n_symbols=(2,), **kwargs):
            super().__init__(n_components, **kwargs)
            self.n_symbols = tuple(n_symbols)

        def _get_n_fit_scalars_per_param(self):
            nc = self.n_components
            return {"s": nc - 1, "t": nc * (nc - 1),
                    "e": nc * sum(m - 1 for m in self.n_symbols)}

        def _init(self, X, lengths=None):
            super()._init(X, lengths)
            rs = check_random_state(self.random_state)
            if self._needs_init("e", "emissionprob_"):
                self.emissionprob_ = [rs.dirichlet(np.ones(m), self.n_components)
                                      for m in self.n_symbols]

        def _check(self):
            super()._check()

        def _check_and_set_n_features(self, X):
            self.n_features = X.shape[1]

        def _compute_likelihood(self, X):
            out = np.ones((X.shape[0], self.n_components))
            for f, e in enumerate(self.emissionprob_):
                out *= e.T[X[:, f]]
            return out

        def _compute_log_likelihood(self, X):
            return np.log(self._compute_likelihood(X))

        def _generate_sample_from_state(self, state, random_state=None):
            rs = check_random_state(random_state)
            return [rs.choice(len(e[state]), p=e[state]) for e in self.emissionprob_]

        def _initialize_sufficient_statistics(self):
            stats = super()._initialize_sufficient_statistics()
            stats["obs"] = [np.zeros((self.n_components, m)) for m in self.n_symbols]
            return stats

        def _accumulate_sufficient_statistics(self, stats, X, lattice, posteriors,
                                              fwdlattice, bwdlattice):
            super()._accumulate_sufficient_statistics(
                stats=stats, X=X, lattice=lattice, posteriors=posteriors,
                fwdlattice=fwdlattice, bwdlattice=bwdlattice)
            if "e" in self.params:
                for f, m in enumerate(self.n_symbols):
                    onehot = np.zeros((X.shape[0], m))
                    onehot[np.arange(X.shape[0]), X[:, f]] = 1.0
                    stats["obs"][f] += posteriors.T @ onehot

        def _do_mstep(self, stats):
            super()._do_mstep(stats)
            if "e" in self.params:
                self.emissionprob_ = [o / o.sum(axis=1, keepdims=True) for o in stats["obs"]]

    return MultiCategoricalHMM


def _time_hmmlearn(df: pd.DataFrame, model: DBN, n_iter: int, seed: int) -> tuple[float, str]:
    cls = _multi_categorical_hmm()
    obs = list(model.observed)
    X = np.stack([df[c].cat.codes.to_numpy() for c in obs], axis=1).astype(np.int64)
    lengths = df.groupby("run", sort=False).size().to_numpy()
    best = np.inf
    impl_best = ""
    for impl in ("scaling", "log"):
        peer = cls(n_components=model.cardinality("hidden_env") * model.cardinality("hidden_state"),
                   n_symbols=[model.cardinality(c) for c in obs], n_iter=n_iter, tol=-np.inf,
                   random_state=seed, implementation=impl, init_params="ste", params="ste")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            peer.n_iter = 1
            peer.fit(X, lengths)  # warm-up (and initialisation)
            peer.init_params = ""
            peer.n_iter = n_iter
            t0 = time.perf_counter()
            peer.fit(X, lengths)
            dt = (time.perf_counter() - t0) / n_iter
        if dt < best:
            best, impl_best = dt, impl
    return best, impl_best


def _time_dbnlab(model: DBN, data, n_iter: int) -> tuple[float, float]:
    """(seconds per EM iteration, seconds to validate and lay out the data once)."""
    t0 = time.perf_counter()
    lay = exact.layout(model, data, min_length=2)
    t_layout = time.perf_counter() - t0
    m = model.copy()
    # warm-up iteration
    counts = exact.expected_counts(lay, m)
    t0 = time.perf_counter()
    for _ in range(n_iter):
        counts = exact.expected_counts(lay, m)
        trans, init = maximise(m, counts, 1.0)
        m.transition.update(trans)
        m.initial.update(init)
    return (time.perf_counter() - t0) / n_iter, t_layout


# ---------------------------------------------------------------------------- benchmark lines
def bench_em_exact(args: argparse.Namespace) -> dict:
    rng = np.random.default_rng(args.seed)
    truth = paper_scale_model(rng=rng)
    df = paper_scale_data(truth, rng=rng, total=2000 if args.quick else 7000)
    start = paper_scale_model(rng=rng)
    n_iter = 2 if args.quick else 5
    # Interleaved repeats, best of each: the machine is shared, timings are noisy.
    ours, peer, t_layout, impl = np.inf, np.inf, np.inf, ""
    for _ in range(1 if args.quick else 3):
        o, tl = _time_dbnlab(start, df, n_iter)
        p, im = _time_hmmlearn(df, start, n_iter, args.seed)
        ours, t_layout = min(ours, o), min(t_layout, tl)
        if p < peer:
            peer, impl = p, im
    return {"benchmark": "em_exact", "dbnlab_s": round(ours, 5), "peer": "hmmlearn",
            "peer_s": round(peer, 5), "ratio": round(ours / peer, 3),
            "peer_implementation": impl, "dbnlab_layout_s": round(t_layout, 4),
            "n_rows": len(df), "n_runs": int(df["run"].nunique()), "joint_states": 20,
            "n_iter": n_iter, "repeats": 1 if args.quick else 3}


def bench_em_scale(args: argparse.Namespace) -> dict:
    rng = np.random.default_rng(args.seed)
    model = paper_scale_model(rng=rng)
    sizes = [10_000, 100_000] if args.quick else [10_000, 100_000, 1_000_000]
    per_step = {}
    for T in sizes:
        # i.i.d. values (state indices): the cost of EM does not depend on where they come from.
        cols = {n: rng.integers(0, model.cardinality(n), size=T) for n in model.observed}
        df = pd.DataFrame(cols)
        # best of a few repeats where cheap (shared machine); one iteration at 1e6
        repeats = 1 if T >= 1_000_000 else 3
        dt = min(_time_dbnlab(model, df, 1)[0] for _ in range(repeats))
        per_step[str(T)] = dt / T
    vals = list(per_step.values())
    return {"benchmark": "em_scale", "seconds_per_step": {k: float(f"{v:.3g}") for k, v in
                                                         per_step.items()},
            "max_over_min": round(max(vals) / min(vals), 3), "joint_states": 20,
            "runs": 1}


def bench_em_particle(args: argparse.Namespace) -> dict:
    """``em_particle``: seconds per particle EM iteration (E-step + M-step, ``n_particles`` per
    run, the default smoother E-step; ``paper_s``: the paper's Algorithms 2 + 3) on the
    paper-scale DBN: ``dbnlab_s`` the fastest of ``n_iter`` iterations (wall clock),
    ``dbnlab_mean_s`` their mean, ``dbnlab_cpu_s`` their mean CPU time (what a loaded machine
    does not inflate). Without ``--quick``, also particle EM against exact EM from the same start
    on the same data: the exact log-likelihood reached (train and held-out runs), the one-step
    predictive accuracy of the 14 non-root variables on the held-out runs (argmax of
    ``predict_next``), iterations and seconds per iteration."""
    from dbnlab.learning.em import fit_em
    from dbnlab.learning.particle_em import ParticleEM, expected_counts, m_step
    from dbnlab.model.data import encode

    def runs_of(model: DBN, n_runs: int, length: int) -> pd.DataFrame:
        """``n_runs`` runs of ``length`` rows, roots on the random schedule of
        :func:`paper_scale_data`."""
        total = n_runs * length
        roots = {}
        for r in model.roots:
            change = rng.random(total) < 0.1
            draws = rng.integers(0, model.cardinality(r), size=total)
            roots[r] = draws[np.maximum.accumulate(np.where(change, np.arange(total), 0))]
        return model.sample([length] * n_runs, rng=rng, roots=pd.DataFrame(roots))

    rng = np.random.default_rng(args.seed)
    truth = paper_scale_model(rng=rng)
    train = runs_of(truth, 40, 50) if args.quick else paper_scale_data(truth, rng=rng)
    start = paper_scale_model(rng=rng)
    n_particles = 1000

    def per_iter(algorithm: str, n_iter: int) -> tuple[float, float, float]:
        """(fastest, mean) wall seconds and mean CPU seconds of one E-step + M-step."""
        m = start.copy()
        enc = encode(m, train)
        run_rng = np.random.default_rng(args.seed)
        wall, cpu = [], []
        for _ in range(n_iter + 1):  # the first one warms up
            t0, c0 = time.perf_counter(), time.process_time()
            trans, init, _ = expected_counts(m, enc.values, enc.starts, enc.lengths,
                                             n_particles=n_particles, rng=run_rng,
                                             algorithm=algorithm)
            m_step(m, trans, init, 1.0)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        return min(wall[1:]), float(np.mean(wall[1:])), float(np.mean(cpu[1:]))

    n_iter = 2 if args.quick else 4
    fast, mean, cpu = per_iter("smoother", n_iter)
    p_fast, p_mean, p_cpu = per_iter("paper", n_iter)
    out = {"benchmark": "em_particle", "dbnlab_s": round(fast, 4), "n_particles": n_particles,
           "dbnlab_mean_s": round(mean, 4), "dbnlab_cpu_s": round(cpu, 4),
           "paper_s": round(p_fast, 4), "paper_mean_s": round(p_mean, 4),
           "paper_cpu_s": round(p_cpu, 4), "n_rows": len(train),
           "n_runs": int(train["run"].nunique()), "n_iter": n_iter}
    if args.quick:
        return out
    test = runs_of(truth, 40, 50)
    enc = encode(truth, test)
    targets = [n for n in truth.observed if n not in truth.roots]

    def scores(m: DBN) -> dict:
        pred = m.predict_next(test)
        acc = np.mean([np.mean(pred[n].argmax(axis=1) == enc.values[:, m.index(n)])
                       for n in targets])
        return {"train_ll": round(float(exact.log_likelihood(m, train)), 2),
                "test_ll": round(float(exact.log_likelihood(m, test)), 2),
                "test_accuracy": round(float(acc), 4)}

    compare = {"truth": scores(truth), "start": scores(start)}
    for name in ("exact", "smoother", "paper"):
        m = start.copy()
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if name == "exact":
                fit_em(m, train, max_iter=500, tol=1e-4, init="model", pseudo_count=1.0)
            else:
                ParticleEM(n_particles=n_particles, max_iter=100, algorithm=name, init="model",
                           pseudo_count=1.0, rng=np.random.default_rng(args.seed + 1)
                           ).fit(m, train)
        dt = time.perf_counter() - t0
        compare[name] = {**scores(m), "n_iter": int(m.n_iter_), "converged": bool(m.converged_),
                         "s_per_iter": round(dt / max(len(m.log_likelihood_history_), 1), 4)}
    out["compare"] = compare
    return out


BENCHMARKS = {"em_exact": bench_em_exact, "em_scale": bench_em_scale,
              "em_particle": bench_em_particle}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    parser.add_argument("--only", nargs="*", choices=sorted(BENCHMARKS), default=None)
    args = parser.parse_args(argv)
    for name, fn in BENCHMARKS.items():
        if args.only and name not in args.only:
            continue
        print(json.dumps(fn(args)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
