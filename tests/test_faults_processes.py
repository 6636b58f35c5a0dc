"""Faults of the processes a run starts (issue 26): workers die with their run, SIGTERM is
Ctrl-C, whatever a plugin raises or does to its process fails its own case alone, and a
case that hangs is stopped by ``case_timeout``.

The misbehaving plugin is a fake distribution (tests/fakes) run by a real ``ehcli``
process, so that it misbehaves in spawned workers too, as a third party's would.
"""

import os
import re
import shlex
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest

from ehcli.store.lock import RunLock
from tests.conftest import EHCLI, base_experiment
from tests.fakes import install

ROGUE = """
import os
import time

import numpy as np
from pydantic import Field
from ehcli.api import Controller, PluginParams


class Rogue(Controller):
    \"\"\"No command. Each step sleeps ``pace`` s; a case with ``bad`` = 1 does, after
    50 ms, what ``mode`` says: raise SystemExit, end its process, or hang.\"\"\"

    api_version = "2.0"

    class Params(PluginParams):
        bad: float = Field(0.0, description="1: this case misbehaves")
        mode: str = Field("exit", description="exit, die or hang")
        pace: float = Field(0.0, ge=0.0, description="s, each step's sleep")

    def step(self, t, meas, ref):
        pace = float(np.max(self.params.pace))
        if pace:
            time.sleep(pace)
        if t > 0.05 and bool(np.any(self.params.bad == 1.0)):
            if self.params.mode == "exit":
                raise SystemExit(7)
            if self.params.mode == "die":
                os._exit(3)
            while True:  # hang
                time.sleep(0.05)
        return np.zeros(self.n)
"""

#: Seconds the test waits for what the issue asks within 5 s (the kernel ends the
#: workers at once, PR_SET_PDEATHSIG): a generous multiple, for a busy CI machine.
PATIENCE = 60.0


@pytest.fixture
def rogue_env(tmp_path):
    """The environment of an ``ehcli`` process that has the fake controller "rogue"."""
    root = tmp_path / "site"
    install(
        root, "fake-rogue", {("controller", "rogue"): "fake_rogue:Rogue"}, {"fake_rogue": ROGUE}
    )
    path = os.pathsep.join(p for p in (str(root), os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path}


def rogue_doc(bad, mode="exit", pace=0.0, duration=0.2, **sweep):
    """One case per value of ``bad``, the rogue controller, no friction."""
    doc = base_experiment(
        experiment={"duration": duration}, sweep={"grid": {"controller.bad": bad}}
    )
    doc["controller"] = {"model": "rogue", "mode": mode, "pace": pace}
    doc["sweep"].update(sweep)
    return doc


def run(env, cwd, *args):
    return subprocess.run(
        [*EHCLI, *map(str, args)], capture_output=True, text=True, env=env, cwd=cwd, timeout=600
    )


def children(pid: int) -> set[int]:
    """The live (not zombie) child processes of ``pid``."""
    found = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found.update(int(c) for c in (task / "children").read_text().split())
        except OSError:
            pass
    return {c for c in found if alive(c)}


def alive(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return status.rsplit(")", 1)[1].split()[0] != "Z"


def wait_for_a_stored_batch(proc, staging: Path) -> None:
    rows = staging / "rows"
    while proc.poll() is None and not list(rows.glob("*.parquet")):
        time.sleep(0.02)  # until the run has stored a batch (no clock: a busy CI)
    assert proc.poll() is None, "the run ended before it could be stopped"


def gone_within(pids: set[int], seconds: float) -> float:
    """Seconds until none of ``pids`` lives (fails past ``seconds``, killing them)."""
    t0 = time.monotonic()
    while any(alive(p) for p in pids):
        if time.monotonic() - t0 > seconds:
            left = [p for p in pids if alive(p)]
            for pid in left:  # no process of a failed test left behind
                os.kill(pid, signal.SIGKILL)
            pytest.fail(f"the run's workers {left} outlived it by {seconds:g} s")
        time.sleep(0.05)
    return time.monotonic() - t0


def start_slow_run(write_experiment, tmp_path, rogue_env):
    """A --jobs 2 run of 8 one-case batches of about 0.4 s each, once it stored a batch."""
    doc = rogue_doc([0.0], pace=0.002, batch_size=1)
    doc["sweep"]["grid"] = {"plant.c_neg": [6e9 + 1e8 * i for i in range(8)]}
    path = write_experiment(doc)
    proc = subprocess.Popen(
        [*EHCLI, "run", str(path), "--out", "X", "--jobs", "2"],
        cwd=tmp_path,
        env=rogue_env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_for_a_stored_batch(proc, tmp_path / ".X.partial")
    workers = children(proc.pid)
    assert len(workers) >= 2, workers
    return path, proc, workers


def assert_resumes(path, tmp_path, rogue_env):
    resumed = run(rogue_env, tmp_path, "run", path, "--out", "X", "--jobs", "2", "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert "another run" not in resumed.stderr
    cases = pd.read_parquet(tmp_path / "X" / "cases.parquet")
    assert list(cases["case"]) == list(range(8)) and (cases["status"] == "ok").all()


def test_kill_9_of_a_two_job_run_leaves_no_worker_and_it_resumes(
    write_experiment, tmp_path, rogue_env
):
    # before: both workers ran on, blocked on their pipe, and held the folder's lock
    path, proc, workers = start_slow_run(write_experiment, tmp_path, rogue_env)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    print(f"workers gone {gone_within(workers, PATIENCE):.2f} s after kill -9")
    assert (tmp_path / ".X.partial").is_dir()
    assert_resumes(path, tmp_path, rogue_env)


def test_sigterm_is_ctrl_c_the_batches_kept_and_the_resume_line_printed(
    write_experiment, tmp_path, rogue_env
):
    path, proc, workers = start_slow_run(write_experiment, tmp_path, rogue_env)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=600) == 143
    stderr = proc.stderr.read()
    assert "Traceback" not in stderr
    assert re.search(r"terminated \(SIGTERM\) after \d+ of 8 cases; the finished batches", stderr)
    again = re.search(r"Resume with: (.*)$", stderr, re.M).group(1)
    assert shlex.split(again)[2:] == [str(path), "--out", "X", "--jobs", "2", "--resume"]
    gone_within(workers, PATIENCE)
    assert (tmp_path / ".X.partial" / "rows").is_dir()
    assert_resumes(path, tmp_path, rogue_env)


def statuses(run_dir: Path) -> list[str]:
    return list(pd.read_parquet(run_dir / "cases.parquet").sort_values("case")["status"])


def errors(run_dir: Path) -> list:
    return list(pd.read_parquet(run_dir / "cases.parquet").sort_values("case")["error"])


@pytest.mark.parametrize("jobs", [1, 2])
def test_systemexit_in_step_fails_its_case_alone(write_experiment, tmp_path, rogue_env, jobs):
    # before: ehcli ended with exit 7, nothing on stderr, no results
    batching = {"batch_size": 1} if jobs == 2 else {}  # inline: one batch, rerun in parts
    path = write_experiment(rogue_doc([0.0, 0.0, 1.0, 0.0], mode="exit", **batching))
    result = run(rogue_env, tmp_path, "run", path, "--out", "r", "--jobs", jobs)
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    assert statuses(tmp_path / "r") == ["ok", "ok", "failed", "ok"]
    assert re.fullmatch(
        r"simulation failed \(controller 'rogue', .*\): SystemExit: 7", errors(tmp_path / "r")[2]
    )


def test_a_worker_killed_by_its_batch_fails_that_batch_alone(write_experiment, tmp_path, rogue_env):
    # before: every batch in flight on the broken pool failed with it
    path = write_experiment(rogue_doc([0.0, 0.0, 1.0, 0.0, 0.0], mode="die", batch_size=1))
    result = run(rogue_env, tmp_path, "run", path, "--out", "r", "--jobs", "2")
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    assert statuses(tmp_path / "r") == ["ok", "ok", "failed", "ok", "ok"]
    assert "WorkerDied: the process died running this batch alone" in errors(tmp_path / "r")[2]


def test_a_case_that_hangs_times_out_and_its_batch_mates_get_their_numbers(
    write_experiment, tmp_path, rogue_env
):
    # 3 s: some sixty times what the other cases take, on a busy machine too
    path = write_experiment(rogue_doc([0.0, 1.0, 0.0], mode="hang"))  # one batch of three
    result = run(rogue_env, tmp_path, "run", path, "--out", "r", "--case-timeout", "3")
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    assert statuses(tmp_path / "r") == ["ok", "failed", "ok"]
    assert re.fullmatch(
        r"timed out \(controller 'rogue', .*\): ran past the time limit, case_timeout = 3 s",
        errors(tmp_path / "r")[1],
    )
    again = re.search(r"Resume with: (.*)$", result.stderr, re.M)
    assert again is None  # a run that finished has nothing to resume
    cases = pd.read_parquet(tmp_path / "r" / "cases.parquet")
    assert (cases["experiment.case_timeout"] == 3.0).all()  # the run says what limit it had


def test_case_timeout_with_dask_is_refused_in_one_line(write_experiment, cli, tmp_path):
    path = write_experiment(base_experiment(experiment={"duration": 0.1, "case_timeout": 5.0}))
    result = cli("run", path, "--executor", "dask")
    assert result.exit_code == 2
    assert "case_timeout: kept on local executors only" in result.stderr
    assert not (tmp_path / "results").exists()


def test_a_forked_child_does_not_hold_its_parents_run_lock(tmp_path):
    # a flock belongs to the open file, shared by fork: a worker that kept it would keep
    # the folder locked after its run died
    lock = RunLock(tmp_path / "lock")
    try:
        child = os.fork()
        if child == 0:  # the child: its copy of the lock's descriptor must be closed
            try:
                os.fstat(lock.fd)
            except OSError:
                os._exit(0)
            os._exit(1)
        _, status = os.waitpid(child, 0)
        assert os.waitstatus_to_exitcode(status) == 0
    finally:
        lock.release()
