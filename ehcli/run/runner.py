"""Runs an experiment's cases in batches and stores the results.

The batches are planned by :mod:`ehcli.run.planning`, run by an executor of
:mod:`ehcli.run.executors` (inline, local processes, Dask) and each finished
batch is committed to the store at once, so memory stays flat as a sweep
grows and an interrupted run can be resumed; run.json is
:mod:`ehcli.run.record`'s.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ehcli.config import Experiment
from ehcli.config.recording import Recording
from ehcli.engine.loop import load_compiled_code, loop_of
from ehcli.errors import UserError
from ehcli.run import planning
from ehcli.run.batch import BatchJob, batch_samples, case_timeout
from ehcli.run.executors import open_executor
from ehcli.run.interrupts import Terminated
from ehcli.run.options import RunOptions
from ehcli.run.planning import CaseSummary, batch_key, planned_jobs
from ehcli.run.progress import Progress
from ehcli.run.record import ROW_UNITS, config_hash, run_info, stored_units
from ehcli.run.time_limit import time_limit
from ehcli.store import RunWriter, StoreError
from ehcli.store.schema import RUN_ID, new_run_id

__all__ = ["Interrupted", "LoopCount", "RunSummary", "run_experiment", "stale_note"]


class Interrupted(Exception):
    """Ctrl-C (or SIGTERM, ``terminated``) during a run: the finished batches are kept
    for ``--resume``."""

    def __init__(self, done: int, total: int, terminated: bool = False):
        what = "terminated (SIGTERM)" if terminated else "interrupted"
        super().__init__(f"{what} after {done} of {total} cases")
        self.done, self.total, self.terminated = done, total, terminated


@dataclass
class RunSummary:
    """What a run produced.

    Attributes
    ----------
    run_dir : Path
        The run's folder, in place.
    cases : pandas.DataFrame
        cases.parquet's rows.
    resumed_cases : int
        Cases a previous run had stored.
    notes : list of str
        The analysis notes run.json keeps (:func:`ehcli.run.record.analysis_notes`).
    loops : list of dict
        run.json's ``loops``: the loop the batches of this run ran on, with the
        reason where it was not the compiled one, and how many batches
        (:class:`LoopCount`).
    timings : dict
        run.json's ``timings`` [s].
    """

    run_dir: Path
    cases: pd.DataFrame
    resumed_cases: int = 0
    notes: list[str] = field(default_factory=list)
    loops: list[dict] = field(default_factory=list)
    timings: dict = field(default_factory=dict)

    @property
    def failed(self) -> bool:
        """True when any case failed (a plugin raised)."""
        return bool((self.cases["status"] == "failed").any())


def run_experiment(
    experiment: Experiment,
    run_dir: Path,
    options: RunOptions | None = None,
    *,
    report: Callable[[dict], None] = lambda row: None,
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
    options : RunOptions, optional
        Batch size, jobs, executor, scheduler, resume (default: one batch size
        as the file says, inline, no resume).
    report : callable
        Called with each case's row as soon as its batch is done.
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
    options = options or RunOptions(experiment.path)
    batch_size, jobs, executor = options.batch_size, options.jobs, options.executor
    scheduler = options.scheduler
    if executor == "dask" and experiment.config.experiment.case_timeout is not None:
        raise UserError(
            "[experiment] case_timeout: kept on local executors only (a Dask task runs in a "
            "worker's thread, where no timer can stop it); leave it out with --executor dask"
        )
    started = time.time()
    identity = config_hash(experiment)
    # a cluster is reached before any folder is made: an unreachable one leaves nothing
    runner = open_executor(executor, jobs, scheduler) if executor == "dask" else None
    rows: list[dict] = []
    writer: RunWriter | None = None
    try:
        # the folder's lock first: a second run to it is refused before it touches anything
        writer = RunWriter(run_dir, identity, options.resume)
        if opened is not None:
            opened(writer)
        rows = writer.done_rows()
        resumed = len(rows)
        done = {row["case"] for row in rows}
        todo = len(experiment.cases) - len(done)
        summary = CaseSummary()  # taken on the way: no pass of its own over every case
        slots = runner.slots if runner is not None else jobs
        jobs_planned = planned_jobs(
            experiment, done, writer.timeseries_dir, batch_size, slots, summary
        )
        # a sweep of one window is planned whole (every batch known, as ever); a
        # larger one batch by batch as the executor takes them: its memory stays flat
        jobs_list: list[BatchJob] | None = (
            list(jobs_planned) if todo <= planning.PLAN_WINDOW else None
        )
        batches = len(jobs_list) if jobs_list is not None else todo
        if runner is None:
            # no more local processes than batches: an idle one would only take its share of threads
            runner = open_executor(executor, min(jobs, max(batches, 1)), None, batches)
        startup = time.perf_counter()
        if runner.kind == "inline" and jobs_list is not None:
            _load_compiled_code(jobs_list, experiment.recording)
        t0 = time.perf_counter()
        tracker = _Tracker(progress)
        loops = LoopCount(experiment.recording)
        feed = loops.count(tracker.register(jobs_list if jobs_list is not None else jobs_planned))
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
        info = run_info(experiment, started, timings, resumed, executor, jobs, command, summary)
        info["loops"] = loops.listed()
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
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM where it is turned into one
        terminated = isinstance(exc, Terminated)
        raise Interrupted(len(rows), len(experiment.cases), terminated) from None
    except OSError as exc:  # what the store's own writes did not already say
        if writer is None:
            raise
        raise StoreError(f"the run stopped: {type(exc).__name__}: {exc}") from None
    finally:
        if runner is not None:
            runner.close()
        if writer is not None:
            writer.close()  # after finish() a no-op; else the staging stays for --resume
    return RunSummary(path, cases, resumed, info["notes"], info["loops"], info["timings"])


def stale_note(writer: RunWriter) -> str | None:
    """The line saying whose dead run's folder ``writer`` took over (None: nobody's)."""
    stale = writer.stale
    if stale is None:
        return None
    return (
        f"taking over {writer.staging} from run pid {stale.get('pid', '?')} (started "
        f"{stale.get('started_at', '?')}), which ended without finishing"
    )


class LoopCount:
    """Which loop each batch of a run runs on, and why where it is not the compiled one.

    By the engine's own choice (:func:`ehcli.engine.loop.loop_of`), asked once
    per kind of batch (its :func:`~ehcli.run.planning.batch_key`) in this
    process, whatever executor runs the batch.
    """

    def __init__(self, recording: Recording | None) -> None:
        self.recording = recording
        self.by_kind: dict[str, tuple[str, str]] = {}
        self.batches: dict[tuple[str, str], int] = {}

    def count(self, jobs: Iterable[BatchJob]) -> Iterator[BatchJob]:
        """``jobs``, each counted as it is taken."""
        for job in jobs:
            kind = batch_key(job.cases[0])
            if kind not in self.by_kind:
                try:
                    self.by_kind[kind] = loop_of(job.cases[:1], self.recording)
                except Exception as exc:  # noqa: BLE001 -- the batch itself fails, labelled
                    self.by_kind[kind] = ("none", f"its plugins failed to start ({exc})")
            loop = self.by_kind[kind]
            self.batches[loop] = self.batches.get(loop, 0) + 1
            yield job

    def listed(self) -> list[dict]:
        """``[{"loop", "reason", "batches"}, ...]``, the compiled loop first."""
        return [
            {"loop": loop, "reason": reason, "batches": n}
            for (loop, reason), n in sorted(
                self.batches.items(), key=lambda i: i[0][0] != "compiled"
            )
        ]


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
    the first batch's computation; a plugin that fails (or hangs past the
    cases' time limit) here fails its batch later, with its reason, as it
    would have anyway.
    """
    seen = set()
    for job in jobs:
        first = job.cases[0]
        kind = (first.controller_cls, first.friction_cls, first.config.estimator.model)
        if kind in seen:
            continue
        seen.add(kind)
        try:
            with time_limit(case_timeout(job.cases)):
                load_compiled_code(job.cases, recording)
        except KeyboardInterrupt:
            raise
        except BaseException:  # noqa: BLE001 -- the batch itself reports it, labelled
            pass
