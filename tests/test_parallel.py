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
        assert client.status == "running"  # a given client is the caller's to close
        by_address = parallel_map(_draw, seeds, scheduler=cluster.scheduler_address, progress=False)
    assert on_dask == serial and by_address == serial


def test_spawn_seeds_stable_and_distinct():
    a, b = spawn_seeds(5, 4), spawn_seeds(5, 4)
    assert a == b and len(set(a)) == 4
    assert spawn_seeds(5, 5)[:4] == a


def test_spawn_seeds_keep_their_values():
    assert spawn_seeds(5, 3) == [15658875773272509128, 6924645418555453511, 1725439304048894018]
    assert spawn_seeds(6, 3) != spawn_seeds(5, 3)


def _fragment_and_free(n: int) -> int:
    """Allocates many small blocks (heap, not mmap), frees all but a few: the heap's pages stay
    with the process unless they are handed back."""
    blocks = [bytearray(1000) for _ in range(n)]
    keep = blocks[-10:]
    del blocks
    return len(keep)


def test_releasing_passes_results_and_errors_through_and_hands_memory_back():
    import pickle
    import sys

    import psutil
    import pytest

    from dbnlab.parallel import Releasing, _malloc_trim

    task = pickle.loads(pickle.dumps(Releasing(_fragment_and_free)))
    with pytest.raises(TypeError):
        task("not a number")
    if not sys.platform.startswith("linux") or _malloc_trim() is None:
        pytest.skip("malloc_trim is glibc's")
    proc = psutil.Process()
    base = proc.memory_info().rss
    _fragment_and_free(300_000)  # ~300 MB of small blocks, freed: the process keeps the pages
    kept = proc.memory_info().rss - base
    assert kept > 100e6, kept
    assert task(300_000) == 10  # the same, then handed back
    left = proc.memory_info().rss - base
    assert left < kept / 2, (kept, left)


def _pid(_: int) -> int:
    import os

    return os.getpid()


def test_fresh_workers_start_new_processes():
    first = set(parallel_map(_pid, range(4), n_jobs=2, progress=False))
    again = set(parallel_map(_pid, range(4), n_jobs=2, progress=False))
    assert again & first  # joblib keeps its workers for the next call ...
    fresh = set(parallel_map(_pid, range(4), n_jobs=2, progress=False, fresh_workers=True))
    assert fresh and not fresh & (first | again)  # ... unless told to start new ones


def _pid_slow(_: int) -> int:
    import os
    import time

    time.sleep(0.2)
    return os.getpid()


_HELD: list = []


def _grow(_: int) -> int:
    """The first call in a worker keeps 350 MB there (as a fold's caches do) and lasts past
    loky's 1-s interval between two memory checks; later calls add nothing."""
    import time

    if not _HELD:
        _HELD.append(np.ones(350_000_000 // 8))
        time.sleep(1.1)
    return 0


def test_heavy_items_after_light_ones_restart_no_worker_with_fresh_workers():
    import warnings

    def heavy(fresh: bool) -> list[str]:
        # light items first, until each of the two new workers has run one (its reference)
        seen = set(parallel_map(_pid, range(2), n_jobs=2, progress=False, fresh_workers=True))
        for _ in range(20):
            if len(seen) == 2:
                break
            seen |= set(parallel_map(_pid_slow, range(4), n_jobs=2, progress=False))
        assert len(seen) == 2
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            parallel_map(_grow, range(4), n_jobs=2, progress=False, fresh_workers=fresh)
        return [str(w.message) for w in caught if "worker stopped" in str(w.message)]

    assert heavy(False)  # the leak guard restarts the workers the light items measured
    assert not heavy(True)
    parallel_map(_pid, range(2), n_jobs=2, progress=False, fresh_workers=True)  # hand the memory back
