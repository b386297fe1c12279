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
        task = Releasing(func)
        gen = joblib.Parallel(n_jobs=n_jobs, return_as="generator")(joblib.delayed(task)(i) for i in items)
        return _collect(gen, bar)
    finally:
        bar.close()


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
