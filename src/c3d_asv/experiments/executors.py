"""Where the runs of a study execute: in this process, a local process pool, or a Dask cluster.

Every executor has the same small interface: :meth:`Executor.map_unordered` takes a
picklable top-level function and a list of items and yields ``(index, outcome)`` pairs as
they finish, in completion order. ``outcome`` is the function's return value, or the
exception that escaped it (or that killed the worker), so one failing run never stops the
others. Executors are context managers; leaving the ``with`` block releases the workers.

- :class:`SerialExecutor`: in this process, one item at a time (``--jobs 1``; debugging).
- :class:`LocalExecutor`: a pool of ``jobs`` worker processes on this machine (default: all
  cores). Workers are started with the ``spawn`` method, each limited to one BLAS/OpenMP and
  one torch thread, so ``jobs`` workers use ``jobs`` cores and nothing is oversubscribed.
- :class:`DaskExecutor`: a ``dask.distributed`` scheduler, for studies that outgrow one
  machine (``--executor dask --scheduler tcp://host:8786``). The workers need the package
  installed; they return their outputs to this process, which does all the writing, so no
  shared file system is needed. The controllers' shared models (the nominal Koopman model,
  the detector calibration) are cached on disk by the control layer: a worker on another
  machine builds its own cache once unless ``C3D_CACHE_DIR`` points to a shared folder.

Examples
--------
>>> from c3d_asv.experiments.executors import SerialExecutor
>>> with SerialExecutor() as ex:
...     sorted(ex.map_unordered(abs, [-2, 3]))
[(0, 2), (1, 3)]
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Protocol, TypeVar

from c3d_asv.errors import C3DInputError

__all__ = [
    "Executor",
    "SerialExecutor",
    "LocalExecutor",
    "DaskExecutor",
    "EXECUTORS",
    "make_executor",
    "limit_threads",
    "available_cores",
]

T = TypeVar("T")
R = TypeVar("R")

#: Names accepted by :func:`make_executor` and ``c3d reproduce --executor``.
EXECUTORS: tuple[str, ...] = ("local", "dask")

_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS",
                "NUMBA_NUM_THREADS")


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS reports it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def limit_threads() -> None:
    """Limit this process to one compute thread (BLAS/OpenMP variables and torch).

    Called in every worker before its first run, so that ``J`` workers use ``J`` cores.
    The environment variables only take effect for libraries not yet loaded; torch's
    intra- and inter-op pools are set directly (the inter-op pool only before first use).
    """
    for var in _THREAD_VARS:
        os.environ[var] = "1"
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        return
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # already used in this process: cannot be changed any more
        pass


class Executor(Protocol):
    """Runs ``fn(item)`` for each item and yields ``(index, outcome)`` as each finishes."""

    #: Number of runs that can proceed at once.
    workers: int

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R | BaseException]]:
        ...

    def __enter__(self) -> Executor: ...

    def __exit__(self, *exc: object) -> None: ...


class SerialExecutor:
    """Run every item in this process, in order (no parallelism).

    Parameters
    ----------
    limit : bool
        Limit this process to one compute thread first (as a worker would be).
    """

    def __init__(self, *, limit: bool = False) -> None:
        self.workers = 1
        self._limit = bool(limit)

    def __enter__(self) -> SerialExecutor:
        if self._limit:
            limit_threads()
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R | BaseException]]:
        """Yield ``(i, fn(items[i]))`` (or the exception it raised) for each item in order."""
        for i, item in enumerate(items):
            try:
                yield i, fn(item)
            except Exception as exc:  # noqa: BLE001 - reported to the caller, run by run
                yield i, exc


class LocalExecutor:
    """A pool of worker processes on this machine.

    Parameters
    ----------
    jobs : int, optional
        Number of worker processes; default: all available cores.
    start_method : str
        ``multiprocessing`` start method; ``"spawn"`` (default) gives every worker a fresh
        interpreter, which is safe with torch and threads.

    Notes
    -----
    At most ``2 * jobs`` items are in flight at once, so the memory held by pending results
    stays small and an interrupted study loses at most that many runs in progress.
    """

    def __init__(self, *, jobs: int | None = None, start_method: str = "spawn") -> None:
        if jobs is not None and (not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 1):
            raise C3DInputError(f"jobs: must be a whole number >= 1, got {jobs!r}")
        if start_method not in multiprocessing.get_all_start_methods():
            raise C3DInputError(
                f"start_method: must be one of {', '.join(multiprocessing.get_all_start_methods())}, got {start_method!r}"
            )
        self.workers = int(jobs) if jobs is not None else available_cores()
        self._start_method = start_method
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> LocalExecutor:
        self._pool = ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context(self._start_method),
            initializer=limit_threads,
        )
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R | BaseException]]:
        """Yield ``(index, outcome)`` as items finish (completion order)."""
        if self._pool is None:
            raise RuntimeError("LocalExecutor: use it inside a 'with' block")
        pending: dict[Future, int] = {}
        nxt = 0
        window = 2 * self.workers
        while nxt < len(items) or pending:
            while nxt < len(items) and len(pending) < window:
                try:
                    pending[self._pool.submit(fn, items[nxt])] = nxt
                except RuntimeError as exc:  # the pool broke (a worker died): report the rest
                    for i in range(nxt, len(items)):
                        yield i, exc
                    nxt = len(items)
                    break
                nxt += 1
            if not pending:
                break
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                i = pending.pop(fut)
                exc = fut.exception()
                yield i, (exc if exc is not None else fut.result())


class DaskExecutor:
    """Runs on a ``dask.distributed`` cluster.

    Parameters
    ----------
    scheduler : str, optional
        Scheduler address, e.g. ``"tcp://10.0.0.5:8786"``.
    client : distributed.Client, optional
        An existing client instead (it is not closed on exit).

    Notes
    -----
    Every task starts by limiting its worker process to one compute thread; run the workers
    with one thread each (``dask worker ADDRESS --nthreads 1 --nworkers N``) so that a worker
    runs one run at a time.
    """

    def __init__(self, *, scheduler: str | None = None, client: Any = None) -> None:
        if (scheduler is None) == (client is None):
            raise C3DInputError("dask executor: give exactly one of a scheduler address or a client")
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise C3DInputError(
                'dask executor: dask.distributed is not installed; pip install "c3d-asv[distributed]"'
            ) from None
        self._address = scheduler
        self._client = client
        self._own = client is None
        self.workers = 1

    def __enter__(self) -> DaskExecutor:
        from distributed import Client

        if self._client is None:
            try:
                self._client = Client(self._address, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise C3DInputError(f"--scheduler: cannot connect to {self._address!r} ({exc})") from None
        threads = self._client.nthreads()
        self.workers = max(1, sum(threads.values()))
        return self

    def __exit__(self, *exc: object) -> None:
        if self._own and self._client is not None:
            self._client.close()
            self._client = None

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R | BaseException]]:
        """Yield ``(index, outcome)`` as items finish on the cluster."""
        from distributed import as_completed

        if self._client is None:
            raise RuntimeError("DaskExecutor: use it inside a 'with' block")
        futures = [self._client.submit(_limited, fn, item, pure=False) for item in items]
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in as_completed(futures):
            i = index[fut.key]
            if fut.status == "finished":
                yield i, fut.result()
            else:
                exc = fut.exception()
                yield i, exc if isinstance(exc, BaseException) else RuntimeError(f"dask task {fut.status}")
            fut.release()


def _limited(fn: Callable[[T], R], item: T) -> R:
    limit_threads()
    return fn(item)


def make_executor(name: str, *, jobs: int | None = None, scheduler: str | None = None) -> Executor:
    """Build the executor called ``name``.

    Parameters
    ----------
    name : {"local", "dask"}
        ``"local"``: a process pool with ``jobs`` workers (``jobs=1``: in this process);
        ``"dask"``: the distributed scheduler at ``scheduler``.
    jobs : int, optional
        Local workers; default all cores.
    scheduler : str, optional
        Dask scheduler address (required for ``"dask"``).

    Raises
    ------
    C3DInputError
        Unknown name, a missing scheduler, or a scheduler given to the local executor.
    """
    if name not in EXECUTORS:
        raise C3DInputError(f"--executor: must be one of {', '.join(EXECUTORS)}, got {name!r}")
    if name == "dask":
        if not scheduler:
            raise C3DInputError("--executor dask: needs --scheduler ADDRESS (e.g. tcp://127.0.0.1:8786)")
        return DaskExecutor(scheduler=scheduler)
    if scheduler:
        raise C3DInputError("--scheduler: only used with --executor dask")
    if jobs == 1:
        return SerialExecutor(limit=True)
    return LocalExecutor(jobs=jobs)
