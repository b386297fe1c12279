"""Online observations benchmark: the features of a run as it goes, once a second, one JSON line.

Run: ``.venv/bin/python benchmarks/online.py [--map data/maps/train/train-00.json] [--seconds 60]
[--seed S]``

A hand-tuned navigation of ``--map`` is simulated first (at most ``--seconds`` of it). Then, as
the decision layer does once a second, the rows logged so far are turned into discrete
observation rows:

``dbnlab_s``: mean seconds per update of :class:`dbnlab.features.dataset.OnlineObserver`
(``advance`` on the rows so far, then ``codes`` of the new rows: the per-tick scan features of
the new rows only, the windows over the last rows kept). ``peer``: ``whole-log``,
:func:`dbnlab.features.dataset.online_observations` without an observer, which recomputes the
features of the whole run so far at every update -- the straightforward way, and what a reader
of :func:`dbnlab.features.extract.compute_features` would write. ``ratio = dbnlab_s / peer_s``.
``identical``: the two give the same state of every variable at every row.

The discretisers are the report's (``data/processed/discretisers.json``) when it has been run,
else fitted here on three random-schedule navigations of the same map.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")

from dbnlab.features.dataset import OnlineObserver, online_observations  # noqa: E402
from dbnlab.features.discretise import Discretisers  # noqa: E402
from dbnlab.features.extract import WINDOW, compute_features  # noqa: E402
from dbnlab.navigation.params import HAND_TUNED  # noqa: E402
from dbnlab.navigation.schedules import RandomSchedule, StaticSchedule  # noqa: E402
from dbnlab.navigation.sim import simulate_run  # noqa: E402
from dbnlab.navigation.world import load_map  # noqa: E402
from dbnlab.rawlog import observable_columns  # noqa: E402

PROJECT = Path(__file__).resolve().parents[1]


def _discretisers(world, seed: int) -> tuple[Discretisers, str]:
    path = PROJECT / "data" / "processed" / "discretisers.json"
    if path.is_file():
        return Discretisers.from_json(path.read_text()), str(path)
    import pandas as pd

    logs = []
    for k in range(3):
        rng = np.random.default_rng([seed, k])
        log, _ = simulate_run(world, RandomSchedule(rng=rng.spawn(1)[0]), rng=rng, run_id=f"fit-{k}")
        logs.append(observable_columns(log))
    feats = compute_features(pd.concat(logs, ignore_index=True))
    return Discretisers.fit(feats, seed=seed, window=WINDOW), "fitted on 3 random-schedule navigations"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default=str(PROJECT / "data" / "maps" / "train" / "train-00.json"))
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    world = load_map(args.map)
    ds, source = _discretisers(world, args.seed)
    log, _ = simulate_run(world, StaticSchedule(HAND_TUNED, name="hand-tuned"),
                          rng=np.random.default_rng(args.seed), run_id="bench", max_time_s=args.seconds)
    log = observable_columns(log)
    t = log["t"].to_numpy()
    cuts = [int(np.searchsorted(t, s, side="left")) for s in np.arange(1.0, t[-1] + 1.0, 1.0)]
    cuts = [c for c in cuts if c > 0]
    observer = OnlineObserver(ds)
    got = []
    t0 = time.perf_counter()
    done = 0
    for c in cuts:
        n = observer.advance(log.iloc[:c])
        got.append(observer.codes(done))
        done = n
    dbnlab_s = (time.perf_counter() - t0) / len(cuts)
    t0 = time.perf_counter()
    for c in cuts:
        whole = online_observations(log.iloc[:c], ds)
    peer_s = (time.perf_counter() - t0) / len(cuts)
    ref = np.column_stack([whole[name].cat.codes.to_numpy() for name in ds])
    print(json.dumps({
        "benchmark": "online",
        "dbnlab_s": round(dbnlab_s, 5),
        "peer": "whole-log",
        "peer_s": round(peer_s, 5),
        "ratio": round(dbnlab_s / peer_s, 4),
        "updates": len(cuts),
        "rows": int(cuts[-1]),
        "identical": bool(np.array_equal(np.concatenate(got), ref)),
        "map": Path(args.map).name,
        "discretisers": source,
    }))


if __name__ == "__main__":
    main()
