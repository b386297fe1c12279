"""Parallel map over independent work items (runs, folds, behaviours), with a progress bar.

Work goes through joblib: local processes by default (``n_jobs``), or a Dask distributed cluster
when a scheduler address (or a ``distributed.Client``) is given. Results come back in the order of
the items, and every item carries its own seed, so the output does not depend on ``n_jobs`` or on
the backend.
"""

from __future__ import annotations

import ctypes
import functools
import sys
from collections.abc import Callable, Iterable, Sequence
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def parallel_map(
    func: Callable[[T], R],
    items: Iterable[T],
    *,
    n_jobs: int = 1,
    scheduler: Any = None,
    desc: str | None = None,
    progress: bool = True,
    fresh_workers: bool = False,
) -> list[R]:
    """``[func(item) for item in items]``, in parallel.

    Parameters
    ----------
    n_jobs
        Local worker processes (-1: all cores; 1: in this process, no pickling).
    scheduler
        A Dask scheduler address (``"tcp://host:8786"``) or a ``distributed.Client``: run the
        items on that cluster instead of local processes.
    desc, progress
        The tqdm progress bar's label, and whether to show it.
    fresh_workers
        Local processes only: start new worker processes for these items instead of reusing
        the workers of an earlier call (see :func:`fresh_local_workers`). For items that grow a
        worker's memory by hundreds of MB (a cross-validation fold) after lighter work.
    """
    from tqdm.auto import tqdm

    items = list(items)
    bar = tqdm(total=len(items), desc=desc, disable=not progress or not items, leave=False)
    try:
        if scheduler is None and (n_jobs == 1 or len(items) <= 1):
            out = []
            for item in items:
                out.append(func(item))
                bar.update()
            return out
        import joblib

        if scheduler is not None:
            client, own = _client(scheduler)
            try:
                with joblib.parallel_config(backend="dask", wait_for_workers_timeout=60):
                    gen = joblib.Parallel(return_as="generator")(joblib.delayed(func)(i) for i in items)
                    return _collect(gen, bar)
            finally:
                if own:
                    client.close()
        if fresh_workers:
            fresh_local_workers()
        task = Releasing(func)
        gen = joblib.Parallel(n_jobs=n_jobs, return_as="generator")(joblib.delayed(task)(i) for i in items)
        return _collect(gen, bar)
    finally:
        bar.close()


def fresh_local_workers() -> None:
    """Shut down the local worker processes that joblib keeps for reuse, so that the next
    :func:`parallel_map` starts new ones.

    joblib's process pool (loky) measures each worker's memory after its first task and restarts
    a worker that has grown by 300 MB from it, warning "A worker stopped while some jobs were
    given to the executor". Workers first used for light tasks (feature extraction) and then
    given heavy ones (a fold of Table 1's cross-validation leaves a worker at 400-750 MB) trip
    that guard on every heavy task; new workers take their reference after a heavy one. Idle
    workers exit; none is started until the next call."""
    from joblib.externals.loky import get_reusable_executor

    # reuse=False replaces the current pool by a new one, which starts its processes only when
    # given work; shutting that one down leaves nothing behind, and joblib builds its own next
    get_reusable_executor(reuse=False).shutdown(wait=True)


def release_memory() -> None:
    """Collect garbage and hand the C heap's free pages back to the system (glibc's
    ``malloc_trim``; elsewhere only the collection).

    A worker that has freed a fold's arrays otherwise keeps their pages: after three folds of
    Table 1's cross-validation a worker held 746 MB, 422 MB with the pages handed back. joblib's
    workers (loky) are restarted when they grow by 300 MB from their size after their first
    task, which costs a new process and its imports, and warns."""
    import gc

    gc.collect()
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


@functools.lru_cache(maxsize=1)
def _malloc_trim() -> Any:
    """glibc's ``malloc_trim``, or ``None`` elsewhere."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None
    fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
    return fn


class Releasing:
    """``func`` for a worker process: calls it, then :func:`release_memory` (picklable when
    ``func`` is)."""

    def __init__(self, func: Callable[..., R]) -> None:
        self.func = func

    def __call__(self, *args: Any, **kwargs: Any) -> R:
        try:
            return self.func(*args, **kwargs)
        finally:
            release_memory()


def _collect(gen: Iterable[R], bar: Any) -> list[R]:
    out = []
    for r in gen:
        out.append(r)
        bar.update()
    return out


def _client(scheduler: Any) -> tuple[Any, bool]:
    from distributed import Client

    if isinstance(scheduler, Client):
        return scheduler, False
    return Client(str(scheduler), timeout="30s"), True


def spawn_seeds(seed: int, n: int) -> Sequence[int]:
    """``n`` independent 64-bit seeds derived from ``seed`` (stable across versions and n_jobs)."""
    import numpy as np

    return [int(s.generate_state(1, dtype=np.uint64)[0]) for s in np.random.SeedSequence(seed).spawn(n)]
