"""The one process pool every parallel step runs on.

:func:`map_tasks` maps a picklable function over a list of tasks and returns the results in
task order, whatever the number of workers: with ``n_jobs == 1`` (or a single task) it runs in
this process, otherwise on a :class:`concurrent.futures.ProcessPoolExecutor`. Results never
depend on ``n_jobs``: each task carries its own inputs (and its own seed where it draws random
numbers), and nothing is shared between tasks.

Workers are forked where the platform allows it (``spawn`` and ``forkserver`` would re-import
an unguarded ``__main__`` script). The workers run numpy code only; Python ≥ 3.12 warns about
forking a threaded parent (torch and tqdm start threads) in general, and that one warning is
silenced around the pool.

Example
-------
>>> from hier_intent.parallel import map_tasks
>>> map_tasks(abs, [-1, 2, -3], n_jobs=1)
[1, 2, 3]
"""

from __future__ import annotations

import multiprocessing
import os
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from typing import Any, TypeVar

__all__ = ["available_cores", "n_workers", "uses_fork", "process_pool", "map_tasks"]

T = TypeVar("T")
R = TypeVar("R")

_FORK_WARNING = r".*fork\(\) may lead to deadlocks"


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask on Linux)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def n_workers(n_jobs: int | None, n_tasks: int) -> int:
    """Workers to start for ``n_tasks`` tasks: ``n_jobs`` (``None`` or ≤ 0: every core), at most one per task.

    Raises
    ------
    ValueError
        If ``n_jobs`` is not an integer.
    """
    if n_jobs is not None and int(n_jobs) != n_jobs:
        raise ValueError(f"n_jobs must be an integer, got {n_jobs!r}")
    want = available_cores() if n_jobs is None or int(n_jobs) <= 0 else int(n_jobs)
    return max(1, min(want, int(n_tasks)))


def uses_fork() -> bool:
    """Whether :func:`process_pool` forks its workers (they then inherit the parent's module state)."""
    return "fork" in multiprocessing.get_all_start_methods()


@contextmanager
def process_pool(workers: int) -> Iterator[Executor]:
    """A process pool of ``workers`` processes (forked where available), shut down on exit."""
    ctx = multiprocessing.get_context("fork" if uses_fork() else "spawn")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_FORK_WARNING, category=DeprecationWarning)
        with ProcessPoolExecutor(max_workers=int(workers), mp_context=ctx) as ex:
            yield ex


def map_tasks(fn: Callable[[T], R], tasks: Sequence[T], n_jobs: int | None = 1,
              on_done: Callable[[int, R], Any] | None = None) -> list[R]:
    """``[fn(task) for task in tasks]``, in task order, on up to ``n_jobs`` worker processes.

    Parameters
    ----------
    fn : callable
        A module-level (picklable) function of one task.
    tasks : sequence
        The tasks; each must be picklable when ``n_jobs > 1``.
    n_jobs : int or None
        Worker processes (``None`` or ≤ 0: every core; 1: this process, no pool).
    on_done : callable, optional
        Called as ``on_done(index, result)`` as each task finishes (in completion order), e.g. to
        advance a progress bar.

    Returns
    -------
    list
        The results, ``results[i] = fn(tasks[i])``.
    """
    tasks = list(tasks)
    workers = n_workers(n_jobs, len(tasks))
    results: list[Any] = [None] * len(tasks)
    if workers == 1:
        for i, task in enumerate(tasks):
            results[i] = fn(task)
            if on_done is not None:
                on_done(i, results[i])
        return results
    with process_pool(workers) as ex:
        futures = {ex.submit(fn, task): i for i, task in enumerate(tasks)}
        for fut in as_completed(futures):
            i = futures[fut]
            results[i] = fut.result()
            if on_done is not None:
                on_done(i, results[i])
    return results
