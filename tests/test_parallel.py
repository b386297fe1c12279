"""parallel_map gives the same ordered results in-process, on processes and on a Dask cluster."""

from __future__ import annotations

import numpy as np

from dbnlab.parallel import parallel_map, spawn_seeds


def _draw(seed: int) -> float:
    return float(np.random.default_rng(seed).normal())


def test_same_results_across_backends():
    seeds = spawn_seeds(123, 6)
    serial = parallel_map(_draw, seeds, n_jobs=1, progress=False)
    procs = parallel_map(_draw, seeds, n_jobs=2, progress=False)
    assert serial == procs
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        on_dask = parallel_map(_draw, seeds, scheduler=client, progress=False)
        by_address = parallel_map(_draw, seeds, scheduler=cluster.scheduler_address, progress=False)
    assert on_dask == serial and by_address == serial


def test_spawn_seeds_stable_and_distinct():
    a, b = spawn_seeds(5, 4), spawn_seeds(5, 4)
    assert a == b and len(set(a)) == 4
    assert spawn_seeds(5, 5)[:4] == a
