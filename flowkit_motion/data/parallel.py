"""Run one parse job per file in a small process pool, keeping order and warnings."""

from __future__ import annotations

import multiprocessing as mp
import warnings
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable, List, Sequence, Tuple

from flowkit.progress import track

__all__ = ["map_jobs"]


def _call(item: Tuple[Callable[[Any], Any], Any]) -> Tuple[Any, List[str]]:
    fn, job = item
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = fn(job)
    return out, [str(w.message) for w in caught]


def map_jobs(
    fn: Callable[[Any], Any], jobs: Sequence[Any], workers: int = 2, stage: str = "parse files"
) -> Tuple[List[Any], List[str]]:
    """``[fn(job) for job in jobs]``, in ``workers`` forked processes when there are many jobs.

    Warnings raised inside a job are collected (a worker process's warnings would never
    reach the caller) and returned in job order, so callers can repeat and cache them.

    Args:
        fn: a module-level function (workers look it up by name). jobs: its arguments.
        workers: processes; 1 (or few jobs, or no ``fork``) runs in this process.
        stage: the name of the progress lines printed where stdout is not a terminal.
    Returns:
        (results in job order, warning messages in job order).

    Example:
        >>> map_jobs(abs, [-1, 2, -3], workers=1)
        ([1, 2, 3], [])
    """
    items = [(fn, j) for j in jobs]
    if workers > 1 and len(items) > 16 and "fork" in mp.get_all_start_methods():
        # fork: workers run only numpy code, and unlike spawn it needs no `if __name__ ==
        # "__main__"` guard in the caller's script
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork")) as ex:
            done = ex.map(_call, items, chunksize=max(1, len(items) // (workers * 8)))
            pairs = list(track(done, stage, total=len(items), unit="job", bar=False))
    else:
        pairs = list(track(map(_call, items), stage, total=len(items), unit="job", bar=False))
    return [r for r, _ in pairs], [m for _, ws in pairs for m in ws]
