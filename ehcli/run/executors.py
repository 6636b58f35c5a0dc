"""Where batches run: inline, on local worker processes, or on a Dask cluster.

Every executor takes :class:`~ehcli.run.batch.BatchJob` objects and yields
each one's rows as it finishes (its time series stored); :func:`open_executor`
chooses one. A batch whose worker dies (a plugin crashed it) fails its cases
alone; a store that cannot be written stops the run.
"""

from __future__ import annotations

import functools
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol

from ehcli.run.batch import BatchJob, case_rows, execute, failure_reason
from ehcli.store import StoreError

__all__ = [
    "IN_FLIGHT",
    "MESSAGE_INTERVAL",
    "BatchProgress",
    "Executor",
    "Throttled",
    "WorkerDied",
    "failed_rows",
    "open_executor",
    "set_numba_threads",
    "usable_cores",
]

#: Told, while a batch runs, ``(batch, samples)``: the index of the batch in
#: the list given to :meth:`Executor.run`, and the samples of each of its
#: cases done so far. Called in the thread that iterates :meth:`Executor.run`.
BatchProgress = Callable[[int, int], None]

#: Seconds between two progress messages a worker sends (at least).
MESSAGE_INTERVAL = 0.25


class Throttled:
    """A :data:`~ehcli.engine.loop.ProgressHook` that forwards at most every
    :data:`MESSAGE_INTERVAL` seconds (and never the total: the batch's end tells it)."""

    def __init__(self, send: Callable[[int], None], total: int) -> None:
        self.send, self.total, self.last = send, total, -math.inf

    def __call__(self, samples: int) -> None:
        now = time.monotonic()
        if samples < self.total and now - self.last >= MESSAGE_INTERVAL:
            self.last = now
            self.send(samples)


def failed_rows(job: BatchJob, where: str, exc: BaseException) -> list[dict]:
    """Rows of a batch whose worker died (a plugin crashed it) or could not take it."""
    return case_rows(job.cases, None, failure_reason(where, job.cases[0], exc), job.varied)


class Executor(Protocol):
    """Where batches run (see :func:`open_executor`)."""

    @property
    def kind(self) -> str:
        """What run.json records as the executor: "inline", "processes" or "dask"."""
        ...

    @property
    def processes(self) -> int:
        """How many processes batches run on."""
        ...

    @property
    def threads(self) -> int | dict[str, int] | None:
        """numba's threads in each process (a Dask cluster's: by worker when they differ)."""
        ...

    @property
    def slots(self) -> int:
        """How many batches can run at once (so many are worth splitting a run into)."""
        ...

    def run(
        self, jobs: Iterable[BatchJob], progress: BatchProgress | None = None
    ) -> Iterator[list[dict]]:
        """Each job's rows as it finishes, in any order, its time series written.

        ``progress``, when given, is told how far each running job is.
        """
        ...

    def close(self) -> None:
        """Stop the workers (unfinished jobs are dropped)."""
        ...


class _Inline:
    """Runs batches one after the other in this process."""

    kind, processes, slots = "inline", 1, 1

    @property
    def threads(self) -> int:
        import numba

        return int(numba.get_num_threads())

    def run(
        self, jobs: Iterable[BatchJob], progress: BatchProgress | None = None
    ) -> Iterator[list[dict]]:
        for index, job in enumerate(jobs):
            hook = None if progress is None else functools.partial(progress, index)
            yield execute(job, hook)

    def close(self) -> None:
        pass


#: In a local worker process: where its batches' progress goes (set by _worker_setup).
_worker_queue: Any = None


def _worker_setup(threads: int, queue: Any = None, parent: int | None = None) -> None:
    """A local worker process: leave Ctrl-C to the parent, share the cores, report
    progress, and die with the run's process (``parent``), however that one ends.

    SIGTERM gets its default action back: a forked worker would otherwise run
    the handler its parent set (``ehcli run`` and ``ehcli tune`` turn SIGTERM
    into an interrupt).
    """
    import signal

    global _worker_queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if parent is not None:
        die_with_parent(parent)
    set_numba_threads(threads)
    _worker_queue = queue


#: Seconds between two looks at the parent, where the kernel cannot be asked (not Linux).
PARENT_POLL = 0.5


def die_with_parent(parent: int) -> None:
    """End this process when ``parent`` ends, be it by kill -9.

    On Linux the kernel sends SIGKILL when the parent dies
    (``prctl(PR_SET_PDEATHSIG)``), even while this process computes in
    compiled code; elsewhere a thread looks at the parent every
    :data:`PARENT_POLL` seconds. A worker left behind would hold its run's
    cores, and a parent blocked on a pipe would never end it.
    """
    import signal

    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1  # <linux/prctl.h>
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:  # it died before the kernel was told
            os._exit(1)
        return
    import threading

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL)
        os._exit(1)

    threading.Thread(target=watch, name="ehcli-parent-watch", daemon=True).start()


def set_numba_threads(threads: int) -> None:
    """numba's threads for the calling thread: ``threads``, within 1 and numba's pool."""
    import numba

    most = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
    numba.set_num_threads(max(1, min(threads, most)))


def _execute_in_worker(job: BatchJob, index: int | None) -> list[dict]:
    """:func:`execute` in a local worker; with an ``index``, progress goes to the parent."""
    queue = _worker_queue
    if index is None or queue is None:
        return execute(job)
    return execute(job, Throttled(lambda samples: queue.put((index, samples)), job.samples))


def _start_method() -> str:
    """``fork`` when forking is safe here, else ``spawn``.

    A forked worker inherits this process's imports (numba, filterpy, pandas:
    about 1.5 s of each worker's start), but forking is safe only while this
    process runs no other thread and numba has not started its thread pool
    (OpenMP's threads do not survive a fork); ``ehcli run --jobs N`` forks
    before it computes anything. Elsewhere (Windows, macOS, after a
    threaded batch) workers are spawned.
    """
    import threading

    if sys.platform != "linux" or threading.active_count() > 1:
        return "spawn"
    parallel = sys.modules.get("numba.np.ufunc.parallel")
    if parallel is not None and getattr(parallel, "_is_initialized", True):
        return "spawn"
    return "fork"


#: Batches in flight per worker process (or Dask thread): the next is ready when
#: one ends, and no more are planned ahead (a large sweep's memory stays flat).
IN_FLIGHT = 2


class WorkerDied(Exception):
    """A batch killed its worker process, run alone (a plugin that exits it, a crash)."""

    def __init__(self) -> None:
        super().__init__(
            "the process died running this batch alone (a plugin that exits it, a crash or "
            "a kill); the batches beside it were rerun without it"
        )


class _ProcessPool:
    """Runs batches on local processes (forked while that is safe, else spawned).

    Workers write their batches' time series themselves (the store is on
    this machine, and the parts need not cross a pipe); their progress comes
    back through a multiprocessing queue given to each worker at its start.

    A worker that dies (a plugin that calls ``os._exit`` or crashes the
    interpreter) breaks the whole pool, and every batch in flight with it:
    those batches are rerun one at a time on a new pool, so that the one that
    kills its worker alone fails, and the others get their numbers.
    """

    def __init__(self, workers: int) -> None:
        import multiprocessing

        self.start_method = _start_method()
        self.context = multiprocessing.get_context(self.start_method)
        self.threads = max(1, usable_cores() // workers)
        self.kind, self.processes, self.slots = "processes", workers, workers
        self.queue = self.context.Queue()
        self.pool = self._new_pool()

    def _new_pool(self) -> Any:
        from concurrent.futures import ProcessPoolExecutor

        return ProcessPoolExecutor(
            self.processes,
            mp_context=self.context,
            initializer=_worker_setup,
            initargs=(self.threads, self.queue, os.getpid()),
        )

    def _drain(self, progress: BatchProgress | None) -> None:
        import queue

        while True:
            try:
                index, samples = self.queue.get_nowait()
            except (queue.Empty, OSError, ValueError):
                return
            if progress is not None:
                progress(index, samples)

    def run(
        self, jobs: Iterable[BatchJob], progress: BatchProgress | None = None
    ) -> Iterator[list[dict]]:
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        report = progress is not None
        planned = enumerate(jobs)
        # future -> (index, job, alone): alone, a batch rerun with nothing beside it
        futures: dict[Any, tuple[int, BatchJob, bool]] = {}
        suspects: list[tuple[int, BatchJob]] = []  # in flight when a worker died
        broken = False

        def fill() -> None:
            # a few batches at a time, so a large sweep is planned as it runs; a
            # suspect alone, so that a pool it breaks says it was this one
            while len(futures) < IN_FLIGHT * self.processes:
                if suspects:
                    if futures:
                        return
                    (index, job), alone = suspects.pop(0), True
                else:
                    taken = next(planned, None)
                    if taken is None:
                        return
                    (index, job), alone = taken, False
                try:
                    future = self.pool.submit(_execute_in_worker, job, index if report else None)
                except BaseException:
                    suspects.insert(0, (index, job))  # not submitted: it runs on the next pool
                    raise
                futures[future] = (index, job, alone)
                if alone:
                    return

        def fill_unless_broken() -> None:
            nonlocal broken
            try:
                fill()
            except BrokenProcessPool:  # it broke since the last look: the next round says why
                broken = True

        fill_unless_broken()
        while futures:
            finished, _ = wait(list(futures), timeout=MESSAGE_INTERVAL, return_when=FIRST_COMPLETED)
            self._drain(progress)
            for future in finished:
                index, job, alone = futures.pop(future)
                try:
                    rows = future.result()
                except StoreError:  # the worker could not write the store: the run stops
                    raise
                except BrokenProcessPool:  # a worker died: which batch killed it?
                    broken = True
                    if not alone:
                        suspects.append((index, job))
                        continue
                    rows = failed_rows(job, "worker process", WorkerDied())
                except Exception as exc:  # the batch could not reach its worker, or come back
                    rows = failed_rows(job, "worker process", exc)
                yield rows
            if broken and not futures:  # every batch of the broken pool is back: a new one
                self._close_pool()
                self.pool, broken = self._new_pool(), False
                suspects.sort(key=lambda item: item[0])
            if not broken:
                fill_unless_broken()

    def _close_pool(self) -> None:
        for process in list((getattr(self.pool, "_processes", None) or {}).values()):
            process.terminate()
        self.pool.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        self._close_pool()
        self.queue.close()
        self.queue.cancel_join_thread()


def usable_cores() -> int:
    """The cores this process may run on (its affinity, else the machine's)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def open_executor(
    executor: str = "local", jobs: int = 1, scheduler: str | None = None, batches: int = 2
) -> Executor:
    """Where batches run: inline, on ``jobs`` local processes, or on Dask.

    The result has ``run(jobs, progress)``, yielding each
    :class:`~ehcli.run.batch.BatchJob`'s rows as it finishes (in any order,
    its time series stored), and ``close()`` (an :class:`Executor`).

    Parameters
    ----------
    executor : {"local", "dask"}
    jobs : int
        Local worker processes (1: inline), or workers of a local Dask cluster.
    scheduler : str, optional
        Address of a Dask scheduler (default: a local cluster).
    batches : int
        How many batches will run: one runs inline, a pool would only cost.

    Raises
    ------
    UserError
        When Dask is missing, the scheduler cannot be reached or has no worker.
    """
    if executor == "dask":
        from ehcli.run.dask_executor import DaskExecutor

        return DaskExecutor(scheduler, max(jobs, 1))
    if jobs > 1 and batches > 1:
        return _ProcessPool(jobs)
    return _Inline()
