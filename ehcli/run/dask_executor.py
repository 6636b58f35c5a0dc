"""Batches on a Dask cluster: the one at a scheduler's address, or a local one.

The client imports Dask only here, when ``--executor dask`` asks for it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from ehcli.errors import UserError
from ehcli.run.batch import BatchJob, SeriesPart, run_batch, write_parts
from ehcli.run.executors import (
    IN_FLIGHT,
    MESSAGE_INTERVAL,
    BatchProgress,
    Throttled,
    failed_rows,
    set_numba_threads,
    usable_cores,
)

__all__ = ["DASK_TIMEOUT", "DaskExecutor", "check_reachable"]

#: Seconds the Dask client waits for a scheduler, then for its first worker.
DASK_TIMEOUT = 10.0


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
    share = threads.get(worker.address) or max(1, usable_cores() // max(worker.state.nthreads, 1))
    set_numba_threads(share)  # numba's thread count is per thread: the task's own
    hook = None
    if topic is not None:
        hook = Throttled(lambda samples: worker.log_event(topic, [index, samples]), job.samples)
    return run_batch(job, hook)


#: The address schemes a client reaches a scheduler by (a bare host:port is tcp).
SCHEMES = ("tcp", "tls", "ws", "wss")


def check_reachable(scheduler: str) -> None:
    """Fail in one line, within :data:`DASK_TIMEOUT` s, unless a scheduler may be at
    ``scheduler``: a known scheme, host and port, something listening, and, over
    plain ``tcp://``, a Dask handshake (a scheduler speaks first; an HTTP server,
    say, waits for a request, and the client would wait on it for ever)."""
    import socket
    from urllib.parse import urlsplit

    address = scheduler if "://" in scheduler else f"tcp://{scheduler}"
    parts = urlsplit(address)
    if parts.scheme not in SCHEMES:
        raise UserError(
            f"--scheduler {scheduler}: scheme {parts.scheme!r} is not one a client reaches a "
            f"scheduler by; give {', '.join(f'{s}://' for s in SCHEMES)} host:port, e.g. "
            "tcp://host:8786"
        )
    try:
        host, port = parts.hostname, parts.port
    except ValueError as exc:
        raise UserError(f"--scheduler {scheduler}: not an address: {exc}") from None
    if not host or port is None:
        raise UserError(f"--scheduler {scheduler}: give host and port, e.g. tcp://host:8786")
    try:
        connection = socket.create_connection((host, port), timeout=DASK_TIMEOUT)
    except OSError as exc:
        raise UserError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
    with connection:
        if parts.scheme != "tcp":
            return  # tls, ws: the handshake is the client's (bounded by _connect)
        try:
            first = connection.recv(16)
        except OSError:  # a timeout: it listens, but says nothing
            first = b""
    if not first or first.startswith(b"HTTP"):
        raise UserError(
            f"--scheduler {scheduler}: something listens there but it is not a Dask "
            f"scheduler (no handshake within {DASK_TIMEOUT:g} s); a scheduler's port is "
            "8786 by default (`dask scheduler` prints its address)"
        )


def _connect(scheduler: str) -> Any:
    """A client of the scheduler at ``scheduler``, or one line why not, within twice
    :data:`DASK_TIMEOUT` whatever the address (the client's own wait is not bounded
    for every transport)."""
    import threading

    from dask.distributed import Client

    made: dict[str, Any] = {}

    def connect() -> None:
        try:
            made["client"] = Client(scheduler, timeout=DASK_TIMEOUT)
        except BaseException as exc:  # noqa: BLE001 -- said in one line below
            made["error"] = exc

    thread = threading.Thread(target=connect, name="ehcli-dask-connect", daemon=True)
    thread.start()
    thread.join(2 * DASK_TIMEOUT)
    if "client" in made:
        return made["client"]
    if "error" in made:
        error = made["error"]
        text = str(error).strip().splitlines()[0] if str(error).strip() else ""
        raise UserError(
            f"--scheduler {scheduler}: cannot connect: {type(error).__name__}: {text}"
        ) from None
    raise UserError(
        f"--scheduler {scheduler}: no Dask scheduler answered within {2 * DASK_TIMEOUT:g} s"
    )


class DaskExecutor:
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
                check_reachable(scheduler)
                self.client = _connect(scheduler)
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
        cores = self.client.run(usable_cores)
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
                    rows, parts = failed_rows(job, "Dask task", exc), []
                write_parts(parts, job.timeseries_dir)
                yield rows
        finally:
            if topic is not None:
                self.client.unsubscribe_topic(topic)

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()
