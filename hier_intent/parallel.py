"""The one executor every parallel step runs on: a local process pool, or Dask.

:func:`map_tasks` maps a picklable function over a list of tasks and returns the results in
task order, whatever runs them:

* with no scheduler active (the default, ``--scheduler local``) on up to ``n_jobs`` local
  processes: with ``n_jobs == 1`` (or a single task) in this process, otherwise on a
  :class:`concurrent.futures.ProcessPoolExecutor`;
* inside ``with scheduler("local:N")`` (a ``dask.distributed`` LocalCluster of N worker
  processes) or ``with scheduler("tcp://HOST:PORT")`` (a running ``dask.distributed``
  scheduler), on the Dask workers, whatever ``n_jobs`` the caller passes.

Results never depend on the executor or on ``n_jobs``: each task carries its own inputs (and its
own seed where it draws random numbers), nothing is shared between tasks, and the results come
back in task order (callers reduce them in that order). Every parallel step of the project —
simulation, estimation and MCP extraction, the Baum–Welch E-step, the classifier sweep,
prediction scoring and the TrajAir protocol — calls :func:`map_tasks` or a
:class:`TaskExecutor`, so one ``--scheduler`` flag moves all of them (docs/scale.md).

Dask is imported only when a Dask scheduler is asked for: the default path does not need it
(``pip install 'hier-intent[dask]'``). A task whose worker dies is re-run on another worker
(the scheduler's ``allowed-failures``, default 3); a result held on a lost worker
(:meth:`TaskExecutor.persist`) is recomputed from its task.

Local workers are forked where the platform allows it (``spawn`` and ``forkserver`` would
re-import an unguarded ``__main__`` script). The workers run numpy code only; Python ≥ 3.12 warns
about forking a threaded parent (torch and tqdm start threads) in general, and that one warning
is silenced around the pool.

Example
-------
>>> from hier_intent.parallel import map_tasks, scheduler
>>> map_tasks(abs, [-1, 2, -3], n_jobs=1)
[1, 2, 3]
>>> with scheduler("local") as ex:  # doctest: +SKIP
...     ex.map(abs, [-1, 2, -3])
[1, 2, 3]
"""

from __future__ import annotations

import contextvars
import logging
import multiprocessing
import os
import re
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar

__all__ = ["available_cores", "n_workers", "uses_fork", "process_pool", "map_tasks", "SchedulerSpec",
           "parse_scheduler", "TaskExecutor", "LocalExecutor", "DaskExecutor", "scheduler", "active_executor",
           "SCHEDULER_HELP", "local_map", "use_executor"]

T = TypeVar("T")
R = TypeVar("R")

_FORK_WARNING = r".*fork\(\) may lead to deadlocks"

#: ``--help`` text of every command's ``--scheduler`` flag.
SCHEDULER_HELP = ("where parallel steps run: local (default: a process pool on this machine), local:N (a Dask "
                  "LocalCluster of N worker processes) or tcp://HOST:PORT (a running dask.distributed scheduler); "
                  "results do not depend on it")

_ACTIVE: contextvars.ContextVar[TaskExecutor | None] = contextvars.ContextVar("hier_intent_executor", default=None)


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
    """Whether :func:`process_pool` forks its workers (they then inherit the parent's module state).

    Only local pools fork: tasks on a Dask scheduler (:func:`active_executor` not None) never
    inherit anything, so a step that relies on inheritance must check both.
    """
    return "fork" in multiprocessing.get_all_start_methods()


@contextmanager
def process_pool(workers: int) -> Iterator[Executor]:
    """A process pool of ``workers`` processes (forked where available), shut down on exit."""
    ctx = multiprocessing.get_context("fork" if uses_fork() else "spawn")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_FORK_WARNING, category=DeprecationWarning)
        with ProcessPoolExecutor(max_workers=int(workers), mp_context=ctx) as ex:
            yield ex


def local_map(fn: Callable[[T], R], tasks: Sequence[T], n_jobs: int | None = 1,
             on_done: Callable[[int, R], Any] | None = None) -> list[R]:
    """``[fn(task) for task in tasks]`` on up to ``n_jobs`` local processes (the local half of :func:`map_tasks`)."""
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
        return collect_results({ex.submit(fn, task): i for i, task in enumerate(tasks)}, on_done)


def collect_results(futures: dict, on_done: Callable[[int, Any], Any] | None = None) -> list[Any]:
    """The results of ``futures`` (future → task index) in task order, calling ``on_done(i, result)``
    as each finishes (in completion order)."""
    results: list[Any] = [None] * len(futures)
    for fut in as_completed(futures):
        i = futures[fut]
        results[i] = fut.result()
        if on_done is not None:
            on_done(i, results[i])
    return results


def map_tasks(fn: Callable[[T], R], tasks: Sequence[T], n_jobs: int | None = 1,
              on_done: Callable[[int, R], Any] | None = None, executor: TaskExecutor | None = None) -> list[R]:
    """``[fn(task) for task in tasks]``, in task order, on the active executor or up to ``n_jobs`` local processes.

    Parameters
    ----------
    fn : callable
        A module-level (picklable) function of one task.
    tasks : sequence
        The tasks; each must be picklable when it runs in another process.
    n_jobs : int or None
        Local worker processes (``None`` or ≤ 0: every core; 1: this process, no pool). Ignored
        when a Dask scheduler is active (:func:`scheduler`) or ``executor`` is given.
    on_done : callable, optional
        Called as ``on_done(index, result)`` as each task finishes (in completion order), e.g. to
        advance a progress bar.
    executor : TaskExecutor, optional
        Run on it (default: the executor of the enclosing :func:`scheduler` block, if any).

    Returns
    -------
    list
        The results, ``results[i] = fn(tasks[i])``.
    """
    ex = executor if executor is not None else _ACTIVE.get()
    if ex is not None:
        return ex.map(fn, tasks, on_done=on_done)
    return local_map(fn, tasks, n_jobs, on_done)


@dataclass(frozen=True)
class SchedulerSpec:
    """A parsed ``--scheduler`` value.

    Attributes
    ----------
    kind : {"local", "cluster", "address"}
        A local process pool, a Dask LocalCluster started here, or a running Dask scheduler.
    workers : int or None
        N of ``local:N``.
    address : str or None
        ``tcp://HOST:PORT`` (or ``tls://``, ``inproc://``) of a running scheduler.
    """

    kind: str
    workers: int | None = None
    address: str | None = None

    @property
    def distributed(self) -> bool:
        """Whether it runs on ``dask.distributed``."""
        return self.kind != "local"


_ADDRESS = re.compile(r"^(tcp|tls|inproc|ucx)://[^\s/]+$")


def parse_scheduler(text: str | None) -> SchedulerSpec:
    """Parse ``local``, ``local:N`` (N ≥ 1) or ``tcp://HOST:PORT``.

    Raises
    ------
    ValueError
        Anything else (the message names ``--scheduler``).
    """
    s = "local" if text is None else str(text).strip()
    if s == "local":
        return SchedulerSpec("local")
    if s.startswith("local:"):
        n = s[len("local:"):]
        if n.isdigit() and int(n) >= 1:
            return SchedulerSpec("cluster", workers=int(n))
        raise ValueError(f"--scheduler {s}: N of local:N must be a positive integer")
    if _ADDRESS.match(s):
        return SchedulerSpec("address", address=s)
    raise ValueError(f"--scheduler must be local, local:N or tcp://HOST:PORT, got {s!r}")


class TaskExecutor:
    """Where tasks run: :class:`LocalExecutor` or :class:`DaskExecutor`.

    Attributes
    ----------
    workers : int
        Tasks that run at once.
    distributed : bool
        Whether the tasks run on ``dask.distributed``.
    """

    workers: int = 1
    distributed: bool = False

    def map(self, fn: Callable[[T], R], tasks: Sequence[T],
            on_done: Callable[[int, R], Any] | None = None) -> list[R]:
        """``[fn(task) for task in tasks]`` in task order (``on_done(index, result)`` in completion order)."""
        raise NotImplementedError

    def persist(self, fn: Callable[[T], R], tasks: Sequence[T]) -> list[Any]:
        """Run ``fn`` on every task and keep each result where it was computed.

        Returns handles, one per task, that later :meth:`map` tasks may contain in place of the
        result (a top-level task or an element of a tuple/list task): Dask resolves them on the
        worker that holds the data, so the data do not travel again (and a result lost with its
        worker is recomputed from its task). Locally the handle is the result itself.
        """
        raise NotImplementedError

    def close(self) -> None:
        """Release what the executor started (nothing by default)."""


class LocalExecutor(TaskExecutor):
    """Up to ``n_jobs`` local processes; ``persist`` computes in this process.

    One pool (forked where available, as :func:`process_pool`) serves every :meth:`map` until
    :meth:`close`: a step that maps many times (the E-steps of a Baum–Welch fit) starts its
    workers once. ``n_jobs == 1``: everything runs in this process.

    Parameters
    ----------
    n_jobs : int or None
        As :func:`map_tasks` (``None``: every core).
    """

    def __init__(self, n_jobs: int | None = None):
        self.n_jobs = n_jobs
        self.workers = n_workers(n_jobs, available_cores() if n_jobs is None or int(n_jobs) <= 0 else int(n_jobs))
        self._pool: ProcessPoolExecutor | None = None

    def map(self, fn, tasks, on_done=None):
        tasks = list(tasks)
        if self.workers == 1 or len(tasks) <= 1:
            return local_map(fn, tasks, 1, on_done)
        with warnings.catch_warnings():  # the workers fork at the first submit
            warnings.filterwarnings("ignore", message=_FORK_WARNING, category=DeprecationWarning)
            if self._pool is None:
                ctx = multiprocessing.get_context("fork" if uses_fork() else "spawn")
                self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx)
            futures = {self._pool.submit(fn, task): i for i, task in enumerate(tasks)}
        return collect_results(futures, on_done)

    def persist(self, fn, tasks):
        return [fn(t) for t in tasks]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self) -> str:
        return f"LocalExecutor(n_jobs={self.n_jobs!r})"


class DaskExecutor(TaskExecutor):
    """Tasks on a ``dask.distributed`` cluster through ``client``.

    Parameters
    ----------
    client : distributed.Client
    cluster : distributed.LocalCluster, optional
        Closed with the executor (a cluster this process started).
    """

    distributed = True

    def __init__(self, client, cluster=None):
        self.client = client
        self.cluster = cluster

    @property
    def workers(self) -> int:  # type: ignore[override]
        """Worker threads of the cluster now (at least 1)."""
        info = self.client.scheduler_info().get("workers", {})
        return max(1, sum(int(w.get("nthreads", 1)) for w in info.values()))

    def map(self, fn, tasks, on_done=None):
        from distributed import as_completed as dask_completed

        futures = [self.client.submit(fn, task, pure=False) for task in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[Any] = [None] * len(futures)
        for fut in dask_completed(futures):
            i = index[fut.key]
            results[i] = fut.result()
            if on_done is not None:
                on_done(i, results[i])
        return results

    def persist(self, fn, tasks):
        return [self.client.submit(fn, task, pure=False) for task in tasks]

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __repr__(self) -> str:
        return f"DaskExecutor({self.client.scheduler.address})"


def _dask_executor(spec: SchedulerSpec) -> DaskExecutor:
    """Start a LocalCluster (``local:N``) or join the scheduler at ``spec.address``."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as e:  # pragma: no cover - depends on the installation
        raise ValueError("--scheduler local:N / tcp://… needs dask.distributed: "
                         "pip install 'hier-intent[dask]'") from e
    if spec.kind == "cluster":
        cluster = LocalCluster(n_workers=int(spec.workers or 1), threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.ERROR)
        return DaskExecutor(Client(cluster), cluster)
    try:
        client = Client(spec.address, timeout=10)
    except (OSError, TimeoutError) as e:
        raise ValueError(f"--scheduler {spec.address}: cannot connect ({e})") from e
    return DaskExecutor(client)


def active_executor() -> TaskExecutor | None:
    """The executor of the enclosing :func:`scheduler` block (None outside one, or for ``local``)."""
    return _ACTIVE.get()


@contextmanager
def use_executor(executor: TaskExecutor | None) -> Iterator[TaskExecutor | None]:
    """Run every :func:`map_tasks` inside the block on ``executor`` (None: the local pool); it stays open."""
    token = _ACTIVE.set(executor)
    try:
        yield executor
    finally:
        _ACTIVE.reset(token)


@contextmanager
def scheduler(spec: str | SchedulerSpec | None = "local", n_jobs: int | None = None) -> Iterator[TaskExecutor]:
    """Run every :func:`map_tasks` inside the block on the executor ``spec`` names.

    Parameters
    ----------
    spec : str or SchedulerSpec
        ``local`` (default: :class:`LocalExecutor` of ``n_jobs``; each step keeps its own
        ``n_jobs``, as without the block), ``local:N`` (a Dask LocalCluster of N single-threaded
        worker processes, closed at the end of the block) or ``tcp://HOST:PORT`` (a running
        ``dask.distributed`` scheduler; its workers must have this package installed).
    n_jobs : int or None
        Processes of ``local``.

    Yields
    ------
    TaskExecutor

    Raises
    ------
    ValueError
        A bad ``spec``, dask not installed, or a scheduler that does not answer.
    """
    parsed = spec if isinstance(spec, SchedulerSpec) else parse_scheduler(spec)
    if not parsed.distributed:
        with LocalExecutor(n_jobs) as local:
            yield local
        return
    ex = _dask_executor(parsed)
    try:
        with use_executor(ex):
            yield ex
    finally:
        ex.close()
