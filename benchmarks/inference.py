"""Exact inference benchmark: one JSON object per line, each with a "benchmark" key.

Run: ``.venv/bin/python benchmarks/inference.py [--quick] [--seed S] [--steps T ...] [--model M --data D]``

``smoothing``: the smoothed marginals of both hidden variables at every step, and the log
evidence, for one run of ``T`` steps of the paper-scale synthetic DBN of ``benchmarks/em.py``
(19 observed variables, hidden variables of 4 and 5 values), every observed cell present. ``dbnlab_s``: :meth:`DBN.smooth` plus :meth:`DBN.log_likelihood` (the best of three);
the peer, in the same run, pyAgrum's junction-tree ``LazyPropagation`` on the network unrolled
over the ``T`` steps (:meth:`DBN.to_pyagrum`), timed from the unrolled network to the last
posterior (unrolling not counted). ``ratio = dbnlab_s / peer_s``; ``max_abs_diff`` between the
two marginals, and the two log evidences, check that both computed the same thing.

pyAgrum's messages are not scaled: on this model its evidence probability underflows to 0 from
about 30 steps on (``peer_log_evidence`` null), and from about 50 steps it cannot compute the
posteriors at all (``peer_error``; dbnlab's scaled messages reach 10^6 steps, see
``benchmarks/em.py``'s ``em_scale``). The default lengths show both.

``navigation_model``: the same comparison on the model ``make report`` learned
(``data/models/navigation.dbn``, its failure hazard a CPD of 1.2 x 10^7 entries) and the first
``--nav-steps`` (12) rows of the first run of its dataset (``data/processed/navigation.parquet``):
smoothing, filtering and one-step prediction at every step and the log-likelihood.
``dbnlab_s``: all four; ``peer_s``: pyAgrum's inferences for the same (one per step for filtering
and for prediction, each with its targets only, so that the steps without evidence are barren;
unrolling not counted: ``unroll_s``). Skipped, saying why, when the report has not been run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from em import paper_scale_data, paper_scale_model  # noqa: E402

from dbnlab.model.pyagrum_io import evidence, node_name  # noqa: E402


def _best_of(fn, repeats: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def bench_smoothing(args: argparse.Namespace, steps: int) -> dict:
    import pyagrum as gum

    rng = np.random.default_rng(args.seed)
    model = paper_scale_model(rng=rng)
    df = paper_scale_data(model, rng=rng, n_runs=1, total=steps)
    run = df.drop(columns="run")

    def ours():
        return model.smooth(df), model.log_likelihood(df)

    dbnlab_s, (marg, ll) = _best_of(ours, 3)
    bn = model.to_pyagrum(steps)
    ev = evidence(model, run)

    def peer():
        ie = gum.LazyPropagation(bn)
        ie.setEvidence(ev)
        ie.makeInference()
        post = {h: np.array([ie.posterior(node_name(h, t)).toarray() for t in range(steps)])
                for h in model.hidden}
        with np.errstate(divide="ignore"):
            return post, float(np.log(ie.evidenceProbability()))

    line = {"benchmark": "smoothing", "steps": steps, "joint_hidden_states": 20,
            "observed_variables": len(model.observed), "dbnlab_s": round(dbnlab_s, 5),
            "peer": "pyagrum-lazypropagation"}
    try:
        peer_s, (theirs, peer_ll) = _best_of(peer, 3)
    except gum.IncompatibleEvidence as e:  # its unscaled messages underflow to 0
        return {**line, "peer_s": None, "ratio": None, "peer_error": str(e).split(":")[0],
                "dbnlab_log_evidence": ll}
    diff = max(float(np.abs(marg[h] - theirs[h]).max()) for h in model.hidden)
    return {**line, "peer_s": round(peer_s, 5), "ratio": round(dbnlab_s / peer_s, 5),
            "max_abs_diff": diff, "dbnlab_log_evidence": ll,
            # float(P(evidence)) underflows to 0 first (a log of -inf), then the posteriors
            "peer_log_evidence": peer_ll if np.isfinite(peer_ll) else None}


def bench_navigation_model(args: argparse.Namespace) -> dict:
    import pandas as pd
    import pyagrum as gum

    from dbnlab import DBN

    line = {"benchmark": "navigation_model", "peer": "pyagrum-lazypropagation"}
    missing = [p for p in (args.model, args.data) if not Path(p).is_file()]
    if missing:
        return {**line, "skipped": f"no {', '.join(map(str, missing))}: run make report first"}
    model = DBN.load(args.model)
    data = pd.read_parquet(args.data)
    run = data[data["run"] == data["run"].iloc[0]].iloc[: args.nav_steps].reset_index(drop=True)
    rows = run.drop(columns="run")
    steps = len(run)
    predicted = [x for x in model.observed if x not in model.roots]

    t0 = time.perf_counter()
    ours = {"smooth": model.smooth(run), "filter": model.filter(run), "predict": model.predict_next(run),
            "ll": model.log_likelihood(run)}
    dbnlab_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    bn = model.to_pyagrum(steps)
    unroll_s = time.perf_counter() - t0

    def posterior(ev, targets):
        ie = gum.LazyPropagation(bn)
        ie.setTargets(set(targets))
        ie.setEvidence(ev)
        ie.makeInference()
        return ie, {n: ie.posterior(n).toarray() for n in targets}

    diff = 0.0
    t0 = time.perf_counter()
    ie, post = posterior(evidence(model, rows), [node_name(h, t) for h in model.hidden for t in range(steps)])
    with np.errstate(divide="ignore"):
        peer_ll = float(np.log(ie.evidenceProbability()))
    diff = max(diff, max(float(np.abs(ours["smooth"][h][t] - post[node_name(h, t)]).max())
                         for h in model.hidden for t in range(steps)))
    for t in range(steps):
        _, post = posterior(evidence(model, rows, until=t + 1), [node_name(h, t) for h in model.hidden])
        diff = max(diff, max(float(np.abs(ours["filter"][h][t] - post[node_name(h, t)]).max()) for h in model.hidden))
        ev = evidence(model, rows, until=t)
        ev.update({node_name(r, t): str(rows[r].iloc[t]) for r in model.roots})
        _, post = posterior(ev, [node_name(x, t) for x in predicted])
        diff = max(diff, max(float(np.abs(ours["predict"][x][t] - post[node_name(x, t)]).max()) for x in predicted))
    peer_s = time.perf_counter() - t0
    return {**line, "steps": steps, "model": str(args.model), "dbnlab_s": round(dbnlab_s, 5),
            "peer_s": round(peer_s, 5), "ratio": round(dbnlab_s / peer_s, 5), "unroll_s": round(unroll_s, 3),
            "max_abs_diff": diff, "dbnlab_log_likelihood": ours["ll"],
            "peer_log_likelihood": peer_ll if np.isfinite(peer_ll) else None}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="one short run (a smoke run)")
    parser.add_argument("--steps", type=int, nargs="*", default=None,
                        help="run lengths (default 20, 40 and 100; --quick: 20)")
    parser.add_argument("--model", default="data/models/navigation.dbn", help="the report's model")
    parser.add_argument("--data", default="data/processed/navigation.parquet", help="its dataset")
    parser.add_argument("--nav-steps", type=int, default=12, help="rows of the navigation run compared")
    args = parser.parse_args(argv)
    steps = args.steps or ([20] if args.quick else [20, 40, 100])
    for t in steps:
        print(json.dumps(bench_smoothing(args, int(t))), flush=True)
    print(json.dumps(bench_navigation_model(args)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
