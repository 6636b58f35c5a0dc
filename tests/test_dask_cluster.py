"""Dask as a real cluster: a `dask scheduler` and two `dask worker` processes in another
working directory; the client writes the store, which equals `--jobs 2`'s bit for bit."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from tests.conftest import EHCLI, base_experiment, cases_of

pytest.importorskip("distributed")

#: The `dask` command beside this Python (its modules when the script is not there).
_DASK = Path(sys.executable).with_name("dask")
SCHEDULER = (
    [str(_DASK), "scheduler"]
    if _DASK.is_file()
    else [sys.executable, "-m", "distributed.cli.dask_scheduler"]
)
WORKER = (
    [str(_DASK), "worker"]
    if _DASK.is_file()
    else [sys.executable, "-m", "distributed.cli.dask_worker"]
)


def stop(proc: subprocess.Popen) -> None:
    """End ``proc`` and what it started (its own session), by its process group."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=5)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait(timeout=5)


@pytest.fixture
def cluster(tmp_path):
    """A scheduler and two one-thread workers, all started in tmp_path/workers."""
    from distributed import Client

    home = tmp_path / "workers"
    home.mkdir()
    started: list[subprocess.Popen] = []

    def start(command):
        log = open(home / f"{len(started)}.log", "w")  # noqa: SIM115 (closed with the process)
        proc = subprocess.Popen(
            command, cwd=home, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        log.close()
        started.append(proc)
        return proc

    try:
        start([*SCHEDULER, "--port", "0", "--no-dashboard", "--scheduler-file", "scheduler.json"])
        # it starts in about 2 s; 120 s is a generous multiple for a busy CI machine
        deadline = time.monotonic() + 120
        while not (home / "scheduler.json").is_file():
            assert time.monotonic() < deadline, (home / "0.log").read_text()
            time.sleep(0.05)
        time.sleep(0.1)  # the file is written whole, but give it its last bytes
        address = json.loads((home / "scheduler.json").read_text())["address"]
        for _ in range(2):
            start(
                [
                    *WORKER,
                    address,
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--memory-limit",
                    "0",
                ]
            )
        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=30)
        yield address, home
    finally:
        for proc in reversed(started):
            stop(proc)


def sweep(path: Path) -> Path:
    """Six cases, noise and friction, every time series stored: two batches on two workers."""
    doc = base_experiment(
        experiment={"duration": 0.5},
        sensors={"position_noise": 1e-6, "pressure_noise": 2e4},
        friction={"model": "karnopp-stribeck"},
        sweep={"grid": {"controller.K3": [1e-11, 1.5e-11, 2e-11], "controller.rho_K": [0, 5e-8]}},
        output={"timeseries": "all"},
    )
    import tomli_w

    path.write_text(tomli_w.dumps(doc))
    return path


def ehcli(*args, cwd):
    """Start ``ehcli ARGS`` in ``cwd`` (a real process); ``.communicate()`` waits for it."""
    return subprocess.Popen(
        [*EHCLI, *map(str, args)],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # so that stop() ends it and its workers
    )


def test_real_cluster_store_equals_two_local_jobs_bit_for_bit(cluster, tmp_path):
    address, workers_home = cluster
    client_home = tmp_path / "client"
    client_home.mkdir()
    path = sweep(client_home / "sweep.toml")
    # both at once (their start-up overlaps); relative --out, resolved in the client's cwd
    on_dask = ehcli(
        "run", path.name, "--executor", "dask", "--scheduler", address, "--out", "out/dask",
        cwd=client_home,
    )  # fmt: skip
    local = ehcli("run", path.name, "--jobs", 2, "--out", "out/local", cwd=client_home)
    for proc in (on_dask, local):
        try:
            _, stderr = proc.communicate(timeout=120)
        finally:
            stop(proc)
        assert proc.returncode == 0, stderr
    dask_dir, local_dir = client_home / "out" / "dask", client_home / "out" / "local"
    # the workers wrote nothing where they run: the client wrote the store
    assert sorted(p.name for p in workers_home.iterdir() if not p.name.endswith(".log")) == [
        "scheduler.json"
    ]
    # (the same cases.parquet but each run's own run_id: compared below, without it)
    parts = sorted(p.name for p in (local_dir / "timeseries").iterdir())
    assert parts == [f"case-{i:06d}.parquet" for i in range(6)]
    assert sorted(p.name for p in (dask_dir / "timeseries").iterdir()) == parts
    for name in parts:
        assert (dask_dir / "timeseries" / name).read_bytes() == (
            local_dir / "timeseries" / name
        ).read_bytes(), name
    pd.testing.assert_frame_equal(
        cases_of(dask_dir),
        cases_of(local_dir),
        check_exact=True,
    )
    info = json.loads((dask_dir / "run.json").read_text())
    cores = len(os.sched_getaffinity(0))
    assert info["executor"] == "dask" and info["processes"] == 2
    assert info["threads_per_process"] == max(1, cores // 2)  # both workers on this host
    assert info["timings"]["batches"] == 2  # one batch split for the two workers
    assert info["scheduler"] == address
    assert json.loads((local_dir / "run.json").read_text())["executor"] == "processes"


def test_unreachable_scheduler_is_one_line_exit_2_and_nothing_written(
    write_experiment, cli, tmp_path
):
    path = write_experiment(base_experiment(experiment={"duration": 0.2}))
    out = tmp_path / "out" / "run"
    result = cli(
        "run", path, "--executor", "dask", "--scheduler", "tcp://127.0.0.1:1", "--out", out
    )
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --scheduler tcp://127.0.0.1:1: "), lines
    assert "cannot connect" in lines[0] and "Traceback" not in result.output
    assert not (tmp_path / "out").exists()


@pytest.fixture
def silent_port():
    """A port that accepts connections and never says a word (an HTTP server's manner)."""
    import socket

    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(8)
        yield listener.getsockname()[1]


@pytest.mark.parametrize(
    "form, says",
    [
        ("tcp://127.0.0.1:{port}", "it is not a Dask scheduler (no handshake within 1 s)"),
        ("127.0.0.1:{port}", "it is not a Dask scheduler (no handshake within 1 s)"),
        ("ws://127.0.0.1:{port}", "cannot connect"),
        ("foo://127.0.0.1:{port}", "scheme 'foo' is not one a client reaches a scheduler by"),
        ("inproc://x", "scheme 'inproc' is not one a client reaches a scheduler by"),
    ],
)
def test_a_scheduler_address_that_is_no_scheduler_is_one_line_in_bounded_time(
    write_experiment, cli, tmp_path, monkeypatch, silent_port, form, says
):
    # before: a plain HTTP port hung the client over 90 s with no output; ws:// gave a
    # tornado traceback; the limit (1 s here, 10 s by default) holds for every form
    from ehcli.run import dask_executor

    monkeypatch.setattr(dask_executor, "DASK_TIMEOUT", 1.0)
    address = form.format(port=silent_port)
    path = write_experiment(base_experiment(experiment={"duration": 0.2}))
    result = cli("run", path, "--executor", "dask", "--scheduler", address, "--out", "o")
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: --scheduler {address}: "), lines
    assert says in lines[0] and "Traceback" not in result.output
    assert not (tmp_path / "o").exists()
