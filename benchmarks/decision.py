"""Decision benchmark: one decision of Algorithm 4 with every candidate, one JSON line.

Run: ``.venv/bin/python benchmarks/decision.py [--model data/models/navigation.dbn]
[--particles 100] [--horizon 30] [--behavior efficient] [--peer-candidates 8] [--seed S]``

``dbnlab_s``: wall-clock seconds of :meth:`dbnlab.decision.ddn.DecisionMaker.decide` (resample the
belief, project every candidate x particles until death or the horizon, confidence classes,
choice; candidates that differ only in controls nothing projected reads are projected once,
``projected_candidates``), median of ``--repeats`` calls, on one core (numpy's elementwise kernels are
single-threaded). The model is the saved navigation model when ``--model`` exists, else the
synthetic model of the same shape and layout (:mod:`dbnlab.decision.synthetic`, layout
``direct``: the parameters act through direct links, as in the learned model); the belief is
random states with the mission under way. Without a saved model, ``figure_layout_dbnlab_s``
also times the decision on the synthetic model in the layout of the paper's Figures 2 and 3
(``figure``), where every parameter acts on the hidden state and every candidate is projected.

``peer``: ``reference-loop``, :func:`dbnlab.decision.projection.project_reference` (the same
projection as plain Python loops over candidates, particles, steps and variables), timed on
``--peer-candidates`` candidates and scaled linearly to all of them (its cost is exactly linear
in the number of candidates); ``peer_s`` is that estimate for the full decision. ``ratio =
dbnlab_s / peer_s``. The two are checked to give the same numbers on the timed candidates (to
10^-12: they add the same terms in another order).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from dbnlab.decision.ddn import DecisionMaker
from dbnlab.decision.projection import CompiledModel, project, project_reference
from dbnlab.decision.rewards import preset
from dbnlab.decision.synthetic import belief_particles, navigation_like_model
from dbnlab.model.dbn import DBN


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="data/models/navigation.dbn")
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--horizon", type=int, default=30)
    ap.add_argument("--behavior", default="mixed")
    ap.add_argument("--peer-candidates", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    if Path(args.model).exists():
        model = DBN.load(args.model)
        source = os.path.abspath(args.model)
    else:
        model = navigation_like_model(rng=rng, layout="direct")
        source = "synthetic"
    objective = preset(args.behavior)
    belief = belief_particles(model, 1000, rng=rng)

    def decision_s(model: DBN, belief: np.ndarray) -> tuple[DecisionMaker, float]:
        dm = DecisionMaker(model, objective, n_particles=args.particles, horizon=args.horizon,
                           use_confidence=model.confidence_counts_ is not None)
        times = []
        for k in range(args.repeats):
            t0 = time.perf_counter()
            dm.decide(belief, rng=np.random.default_rng(args.seed + 1 + k))
            times.append(time.perf_counter() - t0)
        return dm, float(np.median(times))

    dm, dbnlab_s = decision_s(model, belief)
    extra = {}
    if source == "synthetic":
        figure = navigation_like_model(rng=np.random.default_rng(args.seed), layout="figure")
        extra["figure_layout_dbnlab_s"] = round(
            decision_s(figure, belief_particles(figure, 1000, rng=np.random.default_rng(args.seed)))[1], 4)
    # the same projection without pruning the candidates that differ only in controls nothing reads
    full = CompiledModel(model, objective, min_count=dm.compiled.min_count, prune=False)
    picks = belief[np.random.default_rng(args.seed).integers(0, len(belief), size=args.particles)]
    t0 = time.perf_counter()
    project(full, picks, horizon=args.horizon, rng=np.random.default_rng(args.seed))
    unpruned_s = time.perf_counter() - t0

    n_peer = min(args.peer_candidates, dm.compiled.n_candidates)
    sub = CompiledModel(model, objective, candidates=dm.candidates[:n_peer])
    particles = belief[:args.particles]
    t0 = time.perf_counter()
    ref = project_reference(sub, particles, horizon=args.horizon, rng=np.random.default_rng(9))
    peer_part = time.perf_counter() - t0
    vec = project(sub, particles, horizon=args.horizon, rng=np.random.default_rng(9))
    # the same numbers up to the order of the floating-point sums (the status in expectation
    # weights every term by a probability)
    same = bool(np.allclose(ref.utility, vec.utility, rtol=1e-12, atol=1e-12)
                and np.allclose(ref.confidence, vec.confidence, rtol=1e-12, atol=1e-12)
                and np.allclose(ref.p_fail, vec.p_fail, rtol=1e-12, atol=1e-12))
    peer_s = peer_part * dm.compiled.n_candidates / n_peer
    print(json.dumps({
        "benchmark": "decision",
        "dbnlab_s": round(dbnlab_s, 4),
        "peer": "reference-loop",
        "peer_s": round(peer_s, 3),
        "ratio": round(dbnlab_s / peer_s, 5),
        "candidates": dm.compiled.n_candidates,
        "projected_candidates": len(dm.compiled.projected),
        "dbnlab_unpruned_projection_s": round(unpruned_s, 4),
        "particles_per_candidate": args.particles,
        "horizon": args.horizon,
        "sampled_variables": len(dm.compiled.sampled_names),
        "behavior": args.behavior,
        "model": source,
        "peer_timed_candidates": n_peer,
        "peer_identical": same,
        "target_s": 0.1,
        **extra,
    }))


if __name__ == "__main__":
    main()
