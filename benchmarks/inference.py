"""Exact inference benchmark: one JSON object per line, each with a "benchmark" key.

Run: ``.venv/bin/python benchmarks/inference.py [--quick] [--seed S] [--steps T ...]``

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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="one short run (a smoke run)")
    parser.add_argument("--steps", type=int, nargs="*", default=None,
                        help="run lengths (default 20, 40 and 100; --quick: 20)")
    args = parser.parse_args(argv)
    steps = args.steps or ([20] if args.quick else [20, 40, 100])
    for t in steps:
        print(json.dumps(bench_smoothing(args, int(t))), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
