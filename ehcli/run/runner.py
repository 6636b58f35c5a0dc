"""Runs an experiment's cases in batches and stores the results.

Cases batch together (arrays of cases, one compiled plant call per period)
when they share their plugins and every non-float setting; float settings
become per-case arrays (:func:`ehcli.plugin.contracts.stack_params`). Batches run
inline, on local processes (``jobs``) or on a Dask cluster; each finished
batch is committed to the store at once, so memory stays flat as a sweep
grows and an interrupted run can be resumed.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import packages_distributions, version
from pathlib import Path
from typing import Any, Protocol

import pandas as pd

from ehcli.analysis.fit import FIT_METRIC_UNITS
from ehcli.analysis.metrics import ESTIMATE_METRIC_UNITS, METRIC_UNITS
from ehcli.config import Case, Experiment
from ehcli.config.recording import Recording
from ehcli.config.units import experiment_plugins, parameter_units
from ehcli.engine.loop import load_compiled_code
from ehcli.errors import UserError
from ehcli.plugin.registry import resolve_plugin
from ehcli.run.batch import (
    BatchJob,
    SeriesPart,
    batch_samples,
    case_rows,
    execute,
    failure_reason,
    run_batch,
    write_parts,
)
from ehcli.run.progress import Progress
from ehcli.run.provenance import file_sha256, git_commit, library_versions, source_state
from ehcli.store import RunWriter, StoreError
from ehcli.store.schema import RUN_ID, new_run_id

__all__ = [
    "BatchProgress",
    "Executor",
    "Interrupted",
    "ROW_UNITS",
    "RunSummary",
    "analysis_notes",
    "batch_key",
    "config_hash",
    "git_commit",
    "library_versions",
    "open_executor",
    "plan_batches",
    "run_experiment",
    "run_info",
    "split_for_jobs",
    "stale_note",
    "stored_units",
]


class Interrupted(Exception):
    """Ctrl-C during a run: the finished batches are kept for ``--resume``."""

    def __init__(self, done: int, total: int):
        super().__init__(f"interrupted after {done} of {total} cases")
        self.done, self.total = done, total


@dataclass
class RunSummary:
    """What a run produced."""

    run_dir: Path
    cases: pd.DataFrame
    resumed_cases: int = 0

    @property
    def failed(self) -> bool:
        """True when any case failed (a plugin raised)."""
        return bool((self.cases["status"] == "failed").any())


def _structure(value):
    """A setting with its floats blanked: what must agree within a batch."""
    if isinstance(value, dict):
        return {key: _structure(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_structure(item) for item in value]
    return None if isinstance(value, float) else value


def batch_key(case: Case) -> str:
    """Cases with equal keys can run as one batch."""
    parts = {
        "config": _structure(case.config.model_dump()),
        "controller": _structure(case.controller_params.model_dump()),
        "friction": _structure(case.friction_params.model_dump()),
    }
    return json.dumps(parts, sort_keys=True, default=str)


def plan_batches(cases: list[Case], batch_size: int | None = None) -> list[list[Case]]:
    """Group cases by :func:`batch_key`, in case order, at most ``batch_size`` a batch."""
    groups: dict[str, list[Case]] = {}
    for case in cases:
        groups.setdefault(batch_key(case), []).append(case)
    batches: list[list[Case]] = []
    for group in groups.values():
        size = batch_size or len(group)
        batches.extend(group[i : i + size] for i in range(0, len(group), size))
    return batches


def split_for_jobs(batches: list[list[Case]], jobs: int) -> list[list[Case]]:
    """Split the largest batches in halves until there are ``jobs`` of them (or single cases).

    So that ``--jobs N`` keeps N processes busy whenever there are N cases:
    a batch's cases give the same numbers whatever batch they run in, so the
    split changes the time a run takes, never its results.
    """
    batches = [list(batch) for batch in batches]
    while len(batches) < jobs:
        largest = max(range(len(batches)), key=lambda i: len(batches[i]), default=None)
        if largest is None or len(batches[largest]) < 2:
            break
        batch = batches.pop(largest)
        half = (len(batch) + 1) // 2
        batches[largest:largest] = [batch[:half], batch[half:]]
    return batches


def config_hash(experiment: Experiment) -> str:
    """SHA-256 of the experiment as run (file and overrides)."""
    canonical = json.dumps(experiment.raw, sort_keys=True, default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()


@functools.cache
def _distributions_by_package() -> Mapping[str, list[str]]:
    # a scan of every installed distribution (~0.2 s): once per process
    return packages_distributions()


def _distribution_of(kind: str, model: str, prefer: Sequence[str], cls: type) -> tuple[str, str]:
    """Name and version of the installed distribution that holds class ``cls``."""
    info = resolve_plugin(kind, model, "run.json", prefer)
    if info.cls is cls:
        return info.distribution, info.version
    top = cls.__module__.split(".")[0]
    names = _distributions_by_package().get(top, [])
    if not names:
        return "?", "?"
    return names[0], version(names[0])


@dataclass
class _CaseSummary:
    """What run.json and the run's notes need of every case, from one pass over them."""

    used: dict[tuple[str, str], type]  # (kind, model) -> the class that ran
    true_state: dict[str, list[int]]  # the key asking for the true state -> its cases

    def add(self, case: Case) -> None:
        """Count one case in."""
        self.used["controller", case.config.controller.model] = case.controller_cls
        self.used["friction", case.config.friction.model] = case.friction_cls
        key = case.controller_cls.needs(case.controller_params).get("true_state")
        if key is not None:  # the key that asks for it ("" when the controller always does)
            self.true_state.setdefault(key, []).append(case.index)


#: One summary per experiment object (a large sweep's cases are built again per pass).
_SUMMARIES: dict[int, tuple[Experiment, _CaseSummary]] = {}


def _case_summary(experiment: Experiment) -> _CaseSummary:
    """The plugins the cases hold and the cases that feed back the true state (cached)."""
    cached = _SUMMARIES.get(id(experiment))
    if cached is not None and cached[0] is experiment:
        return cached[1]
    summary = _CaseSummary({}, {})
    for case in experiment.cases:
        summary.add(case)
    _remember(experiment, summary)
    return summary


def _remember(experiment: Experiment, summary: _CaseSummary) -> None:
    _SUMMARIES.clear()  # the newest experiment only
    _SUMMARIES[id(experiment)] = (experiment, summary)


def _plugin_versions(experiment: Experiment) -> dict[str, dict]:
    """The plugins that ran: by the classes the cases hold, so a name two
    distributions offer is recorded as the one that actually ran."""
    used = _case_summary(experiment).used
    found = {}
    prefer = experiment.config.plugins.prefer
    for (kind, model), cls in sorted(used.items()):
        key = f"{kind}:{model}"
        distribution, installed = _distribution_of(kind, model, prefer, cls)
        found[key] = {
            "distribution": distribution,
            "version": installed,
            "class": f"{cls.__module__}:{cls.__qualname__}",
            "api_version": getattr(cls, "api_version", None),
            # the checkout the plugin's code ran from (an editable install), else null
            "source": _source_of(cls),
        }
    return found


def _source_of(cls: type) -> dict[str, Any] | None:
    """Commit and dirty flag of the checkout holding ``cls``'s package (None: not in one)."""
    module = sys.modules.get(cls.__module__)
    file = getattr(module, "__file__", None)
    if file is None:
        return None
    package = Path(file).resolve().parent
    top = cls.__module__.split(".")[0]
    while package.name != top and package.parent != package:
        package = package.parent
    return source_state(package)


def analysis_notes(experiment: Experiment) -> list[str]:
    """Warnings that a run used what a real rig cannot have (controllers' ``true_state`` need)."""
    keys = _case_summary(experiment).true_state
    notes = []
    for key, indices in keys.items():
        shown = ", ".join(map(str, indices[:10])) + (" ..." if len(indices) > 10 else "")
        value = getattr(experiment.cases[indices[0]].controller_params, key, None)
        why = f"controller {key} = {value!r}" if value is not None else "the controller's design"
        notes.append(
            f"analysis only: case(s) {shown} feed back the simulated true state "
            f"({why}), which no rig measures"
        )
    return notes


#: Told, while a batch runs, ``(batch, samples)``: the index of the batch in
#: the list given to :meth:`Executor.run`, and the samples of each of its
#: cases done so far. Called in the thread that iterates :meth:`Executor.run`.
BatchProgress = Callable[[int, int], None]

#: Seconds between two progress messages a worker sends (at least).
MESSAGE_INTERVAL = 0.25
#: Seconds the Dask client waits for a scheduler, then for its first worker.
DASK_TIMEOUT = 10.0


class _Throttled:
    """A :data:`~ehcli.engine.loop.ProgressHook` that forwards at most every
    :data:`MESSAGE_INTERVAL` seconds (and never the total: the batch's end tells it)."""

    def __init__(self, send: Callable[[int], None], total: int) -> None:
        self.send, self.total, self.last = send, total, -math.inf

    def __call__(self, samples: int) -> None:
        now = time.monotonic()
        if samples < self.total and now - self.last >= MESSAGE_INTERVAL:
            self.last = now
            self.send(samples)


def _failed_rows(job: BatchJob, where: str, exc: BaseException) -> list[dict]:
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


def _worker_setup(threads: int, queue: Any = None) -> None:
    """A local worker process: leave Ctrl-C to the parent, share the cores, report progress.

    SIGTERM gets its default action back: a forked worker would otherwise run
    the handler its parent set (``ehcli tune`` turns SIGTERM into an interrupt).
    """
    import signal

    global _worker_queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _set_numba_threads(threads)
    _worker_queue = queue


def _set_numba_threads(threads: int) -> None:
    """numba's threads for the calling thread: ``threads``, within 1 and numba's pool."""
    import numba

    most = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
    numba.set_num_threads(max(1, min(threads, most)))


def _execute_in_worker(job: BatchJob, index: int | None) -> list[dict]:
    """:func:`execute` in a local worker; with an ``index``, progress goes to the parent."""
    queue = _worker_queue
    if index is None or queue is None:
        return execute(job)
    return execute(job, _Throttled(lambda samples: queue.put((index, samples)), job.samples))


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


class _ProcessPool:
    """Runs batches on local processes (forked while that is safe, else spawned).

    Workers write their batches' time series themselves (the store is on
    this machine, and the parts need not cross a pipe); their progress comes
    back through a multiprocessing queue given to each worker at its start.
    """

    def __init__(self, workers: int) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.start_method = _start_method()
        context = multiprocessing.get_context(self.start_method)
        threads = max(1, _usable_cores() // workers)
        self.kind, self.processes, self.threads, self.slots = "processes", workers, threads, workers
        self.queue = context.Queue()
        self.pool = ProcessPoolExecutor(
            workers, mp_context=context, initializer=_worker_setup, initargs=(threads, self.queue)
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

        report = progress is not None
        planned = enumerate(jobs)
        futures: dict[Any, BatchJob] = {}

        def submit() -> None:
            # the next batch, if any: a few at a time, so a large sweep is planned as it runs
            for index, job in planned:
                futures[self.pool.submit(_execute_in_worker, job, index if report else None)] = job
                return

        for _ in range(IN_FLIGHT * self.processes):
            submit()
        while futures:
            finished, _ = wait(list(futures), timeout=MESSAGE_INTERVAL, return_when=FIRST_COMPLETED)
            self._drain(progress)
            for future in finished:
                job = futures.pop(future)
                try:
                    rows = future.result()
                except StoreError:  # the worker could not write the store: the run stops
                    raise
                except Exception as exc:  # a worker died (a plugin crashed it): fail its batch
                    rows = _failed_rows(job, "worker process", exc)
                submit()
                yield rows

    def close(self) -> None:
        for process in list(getattr(self.pool, "_processes", {}).values()):
            process.terminate()
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.queue.close()
        self.queue.cancel_join_thread()


def _usable_cores() -> int:
    """The cores this process may run on (its affinity, else the machine's)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _dask_task(
    job: BatchJob, index: int, topic: str | None, threads: Mapping[str, int]
) -> tuple[list[dict], list[SeriesPart]]:
    """A batch on a Dask worker: its share of numba's threads, nothing written.

    Returns the rows and the time series to store, for the client to write
    (the worker may not see the client's folders); progress goes out as
    worker events under ``topic``.
    """
    from distributed import get_worker

    worker = get_worker()
    share = threads.get(worker.address) or max(1, _usable_cores() // max(worker.state.nthreads, 1))
    _set_numba_threads(share)  # numba's thread count is per thread: the task's own
    hook = None
    if topic is not None:
        hook = _Throttled(lambda samples: worker.log_event(topic, [index, samples]), job.samples)
    return run_batch(job, hook)


def _check_reachable(scheduler: str) -> None:
    """Fail at once, in one line, when nothing listens at a ``tcp://`` scheduler address."""
    import socket
    from urllib.parse import urlsplit

    address = scheduler if "://" in scheduler else f"tcp://{scheduler}"
    parts = urlsplit(address)
    if parts.scheme != "tcp":
        return  # tls://, ucx://, ...: the client's own connect says what fails
    try:
        host, port = parts.hostname, parts.port
    except ValueError as exc:
        raise UserError(f"--scheduler {scheduler}: not an address: {exc}") from None
    if not host or port is None:
        raise UserError(f"--scheduler {scheduler}: give host and port, e.g. tcp://host:8786")
    try:
        socket.create_connection((host, port), timeout=DASK_TIMEOUT).close()
    except OSError as exc:
        raise UserError(f"--scheduler {scheduler}: cannot connect: {exc}") from None


class _Dask:
    """Runs batches on a Dask cluster: the one at ``scheduler``, or a local one.

    Workers share nothing with the client but the scheduler: each returns
    its batch's rows and time series, and the client writes the store. Each
    task sets numba's threads to its worker's share of the cores of its
    host (the host's cores over the Dask threads on it, at least one).
    """

    def __init__(self, scheduler: str | None, workers: int) -> None:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise UserError("--executor dask needs Dask: pip install 'ehcli[dask]'") from None
        self.cluster = None
        self.kind = "dask"
        try:
            if scheduler is None:
                self.cluster = LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
                )
                self.client = Client(self.cluster)
            else:
                _check_reachable(scheduler)
                self.client = Client(scheduler, timeout=DASK_TIMEOUT)
        except (OSError, ValueError, TypeError) as exc:
            raise UserError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        try:
            self.client.wait_for_workers(1, timeout=DASK_TIMEOUT)
        except (OSError, TimeoutError):
            self.close()
            raise UserError(
                f"--scheduler {scheduler}: no worker joined within {DASK_TIMEOUT:g} s"
            ) from None
        self.share = self._thread_shares()
        self.processes = len(self.share)
        self.slots = sum(self.nthreads.values())
        shares = set(self.share.values())
        self.threads: int | dict[str, int] = (
            shares.pop() if len(shares) == 1 else dict(sorted(self.share.items()))
        )

    def _thread_shares(self) -> dict[str, int]:
        """numba's threads for each worker: its host's cores over the Dask threads there."""
        workers = self.client.scheduler_info(n_workers=-1)["workers"]
        self.nthreads = {address: int(w.get("nthreads", 1)) for address, w in workers.items()}
        cores = self.client.run(_usable_cores)
        by_host: dict[str, int] = {}
        for address, w in workers.items():
            host = w.get("host", address)
            by_host[host] = by_host.get(host, 0) + self.nthreads[address]
        return {
            address: max(1, int(cores.get(address, 1)) // by_host[w.get("host", address)])
            for address, w in workers.items()
        }

    def run(
        self, jobs: Iterable[BatchJob], progress: BatchProgress | None = None
    ) -> Iterator[list[dict]]:
        import queue
        import uuid

        events: queue.Queue[tuple[str, Any]] = queue.Queue()
        topic = None
        if progress is not None:
            topic = f"ehcli-progress-{uuid.uuid4().hex}"
            self.client.subscribe_topic(topic, lambda event: events.put(("progress", event[1])))
        futures: dict[Any, tuple[Any, BatchJob]] = {}
        planned = enumerate(jobs)

        def submit() -> None:
            # the next batch, if any: a few per worker thread in flight at a time
            for index, job in planned:
                # the worker gets no path of this machine: the client writes the parts
                remote = dataclasses.replace(job, timeseries_dir=Path("."))
                future = self.client.submit(
                    _dask_task, remote, index, topic, self.share, pure=False
                )
                future.add_done_callback(lambda f: events.put(("done", f)))
                futures[future.key] = (future, job)
                return

        for _ in range(IN_FLIGHT * max(self.slots, 1)):
            submit()
        try:
            while futures:
                try:
                    what, item = events.get(timeout=MESSAGE_INTERVAL)
                except queue.Empty:
                    continue
                if what == "progress":
                    if progress is not None:
                        progress(int(item[0]), int(item[1]))
                    continue
                future, job = futures.pop(item.key)
                submit()
                try:
                    rows, parts = future.result()
                except Exception as exc:  # the worker died or the task could not run
                    rows, parts = _failed_rows(job, "Dask task", exc), []
                write_parts(parts, job.timeseries_dir)
                yield rows
        finally:
            if topic is not None:
                self.client.unsubscribe_topic(topic)

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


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
        return _Dask(scheduler, max(jobs, 1))
    if jobs > 1 and batches > 1:
        return _ProcessPool(jobs)
    return _Inline()


def run_experiment(
    experiment: Experiment,
    run_dir: Path,
    report: Callable[[dict], None] = lambda row: None,
    batch_size: int | None = None,
    jobs: int = 1,
    executor: str = "local",
    scheduler: str | None = None,
    resume: bool = False,
    progress: Progress | None = None,
    opened: Callable[[RunWriter], None] | None = None,
    command: Sequence[str] | None = None,
) -> RunSummary:
    """Run every case of ``experiment`` and store the run in ``run_dir``.

    Parameters
    ----------
    experiment : Experiment
        Loaded and validated (:func:`ehcli.config.load_experiment`).
    run_dir : Path
        Destination folder; replaced only once the new run is complete.
    report : callable
        Called with each case's row as soon as its batch is done.
    batch_size : int, optional
        At most this many cases a batch (default: ``[sweep] batch_size``).
    jobs : int
        Local worker processes (1: run inline); workers of a local Dask cluster.
    executor : {"local", "dask"}
    scheduler : str, optional
        Address of a Dask scheduler (default: start a local cluster).
    resume : bool
        Keep the batches a previous, interrupted run of the same experiment stored.
    progress : ehcli.run.progress.Progress, optional
        Told the run's samples × cases (the stored ones as done), how far
        each running batch is, and each batch's end.
    opened : callable, optional
        Called with the :class:`~ehcli.store.RunWriter` once the folder is
        locked and opened, before any batch runs (its ``stale`` tells whose
        dead run's folder it took over: :func:`stale_note`).
    command : sequence of str, optional
        The command run.json records (default ``sys.argv``; the Python API
        gives the ``ehcli run`` command that does what it did).

    Raises
    ------
    Interrupted
        On Ctrl-C; the finished batches stay for a resume.
    UserError
        Before anything is written: when a Dask scheduler cannot be reached,
        another live run writes ``run_dir`` (its lock), or ``run_dir`` cannot
        be made there (see :class:`~ehcli.store.RunWriter`).
    StoreError
        When the filesystem fails during the run (a full disk); the staging
        folder keeps the finished batches for a resume.
    """
    started = time.time()
    identity = config_hash(experiment)
    # a cluster is reached before any folder is made: an unreachable one leaves nothing
    runner = open_executor(executor, jobs, scheduler) if executor == "dask" else None
    rows: list[dict] = []
    writer: RunWriter | None = None
    try:
        # the folder's lock first: a second run to it is refused before it touches anything
        writer = RunWriter(run_dir, identity, resume)
        if opened is not None:
            opened(writer)
        rows = writer.done_rows()
        resumed = len(rows)
        done = {row["case"] for row in rows}
        todo = len(experiment.cases) - len(done)
        planned_jobs = _planned_jobs(
            experiment,
            done,
            writer.timeseries_dir,
            batch_size,
            runner.slots if runner is not None else jobs,
            PLAN_WINDOW,
        )
        # a sweep of one window is planned whole (every batch known, as ever); a
        # larger one batch by batch as the executor takes them: its memory stays flat
        jobs_list: list[BatchJob] | None = list(planned_jobs) if todo <= PLAN_WINDOW else None
        batches = len(jobs_list) if jobs_list is not None else todo
        if runner is None:
            # no more local processes than batches: an idle one would only take its share of threads
            runner = open_executor(executor, min(jobs, max(batches, 1)), None, batches)
        startup = time.perf_counter()
        if runner.kind == "inline" and jobs_list is not None:
            _load_compiled_code(jobs_list, experiment.recording)
        t0 = time.perf_counter()
        tracker = _Tracker(progress)
        feed = tracker.register(jobs_list if jobs_list is not None else planned_jobs)
        if progress is not None:
            # the stored cases only: iterating experiment.cases would build every case
            stored = sum(batch_samples([experiment.cases[i]], experiment.recording) for i in done)
            if jobs_list is not None:
                planned = sum(job.samples * len(job.cases) for job in jobs_list)
            else:  # every case as long as the first still to run (exact unless duration is swept)
                first = next(i for i in range(len(experiment.cases)) if i not in done)
                planned = todo * batch_samples([experiment.cases[first]], experiment.recording)
            progress.begin(stored + planned, resumed, stored)
        running = None if progress is None else tracker.running
        for batch_rows in runner.run(feed, running):
            writer.commit_rows(batch_rows, ROW_UNITS)
            rows.extend(batch_rows)
            for row in batch_rows:
                report(row)
            tracker.finished(batch_rows)
        timings = {
            "wall_seconds": time.time() - started,
            "compute_seconds": time.perf_counter() - t0,
            "startup_seconds": t0 - startup,
            "batches": len(tracker.jobs),
        }
        cases = pd.DataFrame(rows).sort_values("case", ignore_index=True)
        info = run_info(experiment, identity, started, timings, resumed, executor, jobs, command)
        info["executor"] = runner.kind
        info["processes"] = runner.processes
        info["threads_per_process"] = runner.threads
        method = getattr(runner, "start_method", None)  # local processes: fork or spawn
        if method is not None:
            info["start_method"] = method
        if scheduler is not None:
            info["scheduler"] = scheduler
        if runner is not None:
            runner.close()
            runner = None
        info["run_id"] = run_id = new_run_id(experiment.config.experiment.name, started)
        cases.insert(0, RUN_ID, run_id)  # rows of several runs read together say whose
        cases["error"] = cases["error"].astype("string")  # text, also when no case failed
        path = writer.finish(cases, stored_units(experiment), experiment.raw, info)
    except KeyboardInterrupt:
        raise Interrupted(len(rows), len(experiment.cases)) from None
    except OSError as exc:  # what the store's own writes did not already say
        if writer is None:
            raise
        raise StoreError(f"the run stopped: {type(exc).__name__}: {exc}") from None
    finally:
        if runner is not None:
            runner.close()
        if writer is not None:
            writer.close()  # after finish() a no-op; else the staging stays for --resume
    return RunSummary(path, cases, resumed)


def stale_note(writer: RunWriter) -> str | None:
    """The line saying whose dead run's folder ``writer`` took over (None: nobody's)."""
    stale = writer.stale
    if stale is None:
        return None
    return (
        f"taking over {writer.staging} from run pid {stale.get('pid', '?')} (started "
        f"{stale.get('started_at', '?')}), which ended without finishing"
    )


class _Tracker:
    """Turns the executors' per-batch reports into a :class:`Progress` of samples × cases.

    Batches are registered as the executor takes them (:meth:`register`), by
    their position in the plan, which is the index the executors report.
    """

    def __init__(self, progress: Progress | None) -> None:
        self.progress = progress
        self.jobs: list[BatchJob | None] = []  # None once finished: its cases let go
        self.first_case: dict[int, int] = {}

    def register(self, jobs: Iterable[BatchJob]) -> Iterator[BatchJob]:
        """``jobs``, each recorded as it is taken."""
        for job in jobs:
            self.first_case[job.cases[0].index] = len(self.jobs)
            self.jobs.append(job)
            yield job

    def running(self, index: int, samples: int) -> None:
        """Batch ``index`` has ``samples`` samples of each of its cases done."""
        job = self.jobs[index]
        if self.progress is not None and job is not None:
            # (a late message of a finished batch counts no more)
            self.progress.advance(index, samples * len(job.cases))

    def finished(self, rows: list[dict]) -> None:
        """The batch these rows are of is done (its cases are let go)."""
        index = self.first_case.pop(min(row["case"] for row in rows))
        job = self.jobs[index]
        assert job is not None  # each batch finishes once
        self.jobs[index] = None
        if self.progress is not None:
            self.progress.finish_batch(index, len(job.cases), job.samples * len(job.cases))


def _load_compiled_code(jobs: list[BatchJob], recording: Recording | None) -> None:
    """Load the compiled code every kind of batch runs on, before the batches are timed.

    Numba's start-up and cache loads (about half a second in a fresh process,
    whatever the batch) then count as ``startup_seconds`` in run.json, not as
    the first batch's computation; a plugin that fails here fails its batch
    later, with its reason, as it would have anyway.
    """
    seen = set()
    for job in jobs:
        first = job.cases[0]
        kind = (first.controller_cls, first.friction_cls, first.config.estimator.model)
        if kind in seen:
            continue
        seen.add(kind)
        try:
            load_compiled_code(job.cases, recording)
        except Exception:  # noqa: BLE001 -- the batch itself reports it, labelled
            pass


def stored_units(experiment: Experiment) -> dict[str, str]:
    """The unit of every column of the run's cases.parquet: its metrics' (:data:`ROW_UNITS`)
    and its parameters', as the core tables and the run's plugins declare them."""
    plugins = experiment_plugins(experiment.raw)
    return {**ROW_UNITS, RUN_ID: "", **parameter_units(experiment.varied_keys, plugins)}


#: Units of the columns of cases.parquet.
ROW_UNITS: dict[str, str] = {
    "case": "",
    "status": "",
    "error": "",
    "u_rms_difference": "V",
    **METRIC_UNITS,
    **ESTIMATE_METRIC_UNITS,
    **FIT_METRIC_UNITS,  # a driven run's
}


#: Cases planned into batches at a time: a sweep up to this size is planned whole,
#: a larger one window by window, so that only a window's cases are held at once
#: (the cases of different windows never share a batch; their numbers do not change).
PLAN_WINDOW = 10_000


def _planned_jobs(
    experiment: Experiment,
    done: set[int],
    timeseries_dir: Path,
    batch_size: int | None,
    jobs: int,
    window: int,
) -> Iterator[BatchJob]:
    """The batch jobs of the cases not in ``done``, planned ``window`` cases at a time.

    Each case is built once here; the summary run.json needs is taken on the
    way (when every case is planned), so that no pass builds them all again.
    """
    n = len(experiment.cases)
    summary = _CaseSummary({}, {})
    for start in range(0, n, window):
        cases = [experiment.cases[i] for i in range(start, min(n, start + window))]
        for case in cases:
            summary.add(case)
        todo = [case for case in cases if case.index not in done]
        if todo:
            yield from _batch_jobs(experiment, todo, timeseries_dir, batch_size, jobs)
    if _SUMMARIES.get(id(experiment), (None,))[0] is not experiment:
        _remember(experiment, summary)


def _batch_jobs(
    experiment: Experiment,
    todo: list[Case],
    timeseries_dir: Path,
    batch_size: int | None,
    jobs: int = 1,
) -> list[BatchJob]:
    """The cases still to run, as batch jobs that write into ``timeseries_dir``.

    At least ``jobs`` batches when there are that many cases (:func:`split_for_jobs`).
    """
    output = experiment.config.output
    total = len(experiment.cases)
    batches = split_for_jobs(
        plan_batches(todo, batch_size or experiment.config.sweep.batch_size), jobs
    )
    return [
        BatchJob(
            batch,
            experiment.recording,
            timeseries_dir,
            [output.stores(case.index, total) for case in batch],
            output.every,
            experiment.varied_keys,
        )
        for batch in batches
    ]


def run_info(
    experiment: Experiment,
    identity: str,
    started: float,
    timings: dict,
    resumed: int,
    executor: str,
    jobs: int,
    command: Sequence[str] | None = None,
) -> dict:
    """run.json: what ran, where, with which versions and plugins, how long it took."""
    import ehcli

    experiment_repository = source_state(experiment.path.resolve(), whole_repository=True)
    info = {
        "ehcli_command": list(sys.argv if command is None else command),
        "versions": library_versions(("dask",) if executor == "dask" else ()),
        # the code that ran: ehcli's checkout (an editable install), else null
        "code": source_state(Path(ehcli.__file__).resolve().parent),
        "plugins": _plugin_versions(experiment),
        "config_hash": identity,
        "experiment_file": str(experiment.path),
        "experiment_repository": experiment_repository,
        "git_commit": None if experiment_repository is None else experiment_repository["commit"],
        "seed": experiment.config.experiment.seed,
        "n_cases": len(experiment.cases),
        "resumed_cases": resumed,
        "host": platform.node(),
        "executor": executor,
        "jobs": jobs,
        "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
        "timings": timings,
        "notes": analysis_notes(experiment),
    }
    if experiment.recording is not None:
        info["replay"] = {
            "file": str(experiment.recording.path),
            "sha256": file_sha256(experiment.recording.path),
            "samples": int(experiment.recording.t.size),
            "missing_samples": experiment.recording.missing,
        }
    return info
