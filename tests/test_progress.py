"""Progress inside a batch: the bar on a terminal and the plain lines in a log move
while a batch runs, a resumed run counts its stored cases, the end says how long."""

import os
import pty
import re
import select
import subprocess
import time

import pytest

from ehcli.run.progress import BAR_INTERVAL, LOG_INTERVAL, Progress
from tests.conftest import EHCLI, base_experiment, interrupt_second_batch
from tests.fakes import install

CASES = 24  # more than CASE_LINES: the progress alone, no line per case
#: "3/24 cases (42%)", as the bar and the plain lines both write it
# "3/24 cases (42%)" in a log, "3/24 cases  42%|###" on tqdm's bar
COUNT = re.compile(r"(\d+)/(\d+) cases[ (]+(\d+)%")
INSIDE = re.compile(r"\b0/24 cases[ (]+[1-9]")  # a report of the running batch
#: Seconds a sample of the paced controller takes at least, whatever the engine's speed.
PACE = 0.0005
PACED = f"""
import time

import numpy as np
from ehcli.api import Controller


class Paced(Controller):
    \"\"\"No command; each step takes {PACE} s, so a batch lasts as long as its samples.\"\"\"

    api_version = "2.0"

    def step(self, t, meas, ref):
        time.sleep({PACE})
        return np.zeros(self.n)
"""


@pytest.fixture
def paced(tmp_path):
    """PYTHONPATH of a fake distribution with the controller "paced" (tests/fakes)."""
    root = tmp_path / "site"
    install(
        root, "fake-paced", {("controller", "paced"): "fake_paced:Paced"}, {"fake_paced": PACED}
    )
    return str(root)


def one_batch_doc(duration: float, controller: str = "alleyne-c2") -> dict:
    """CASES cases in one batch (the default batch size), ``duration`` s each."""
    doc = base_experiment(
        experiment={"duration": duration},
        sweep={"grid": {"plant.c_neg": [6e9 + 1e8 * i for i in range(CASES)]}},
    )
    if controller != "alleyne-c2":
        doc["controller"] = {"model": controller}
    return doc


def counts(lines):
    return [tuple(map(int, m.groups())) for m in map(COUNT.search, lines) if m]


def assert_moves_inside_the_batch(updates):
    """Several updates with 0 cases done and a growing share of the samples, then the end."""
    inside = [(done, percent) for done, total, percent in updates if 0 < percent < 100]
    assert len(inside) >= 2, updates
    assert all(done == 0 for done, _ in inside), updates  # one batch: no case ends before it
    percents = [percent for _, percent in inside]
    assert percents == sorted(percents) and percents[0] < percents[-1], updates
    assert updates[-1][:2] == (CASES, CASES), updates
    # 100 % only once every case is stored (a batch's samples all run is not yet stored)
    assert all(percent < 100 for done, total, percent in updates if done < total), updates


def env(site, **extra):
    """This environment, the fake distributions of ``site`` first on the path."""
    path = os.pathsep.join(p for p in (site, os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path, **extra}


def test_plain_lines_while_the_batch_runs(write_experiment, tmp_path, paced):
    path = write_experiment(one_batch_doc(3.0, "paced"))  # at least 1.5 s
    proc = subprocess.Popen(
        [*EHCLI, "run", str(path), "--out", "out"],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env(paced, EHCLI_PROGRESS_INTERVAL="0.3"),
    )
    arrived = []  # (seconds, line) as the lines come, not after the run
    assert proc.stderr is not None
    for line in proc.stderr:
        arrived.append((time.monotonic(), line.rstrip("\n")))
    assert proc.wait(timeout=120) == 0, arrived
    lines = [line for _, line in arrived]
    assert all(line.startswith("progress: ") for line in lines), lines
    assert_moves_inside_the_batch(counts(lines))
    first_inside = next(t for t, line in arrived if INSIDE.search(line))
    assert arrived[-1][0] - first_inside > 0.5, "the lines came only at the end"
    rate = r"(\? samples/s, \? left|[\d.]+[kMG]? samples/s, (\d+:)?\d\d:\d\d left)"
    assert re.fullmatch(rf"progress: 0/24 cases \(\d+%\), {rate}", lines[1]), lines
    assert re.fullmatch(r"progress: 24/24 cases in \d+ s, [\d.]+ cases/s", lines[-1]), lines


def read_terminal(fd, proc, timeout=120):
    """What the child wrote to the pseudo-terminal, in chunks with their arrival times."""
    chunks, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.1)
        if ready:
            try:
                data = os.read(fd, 65536)
            except OSError:  # EIO: the child closed its end
                break
            if not data:
                break
            chunks.append((time.monotonic(), data.decode(errors="replace")))
        elif proc.poll() is not None:
            break
    return chunks


def test_bar_on_a_terminal_while_the_batch_runs(write_experiment, tmp_path, paced):
    path = write_experiment(one_batch_doc(3.0, "paced"))
    leader, follower = pty.openpty()
    try:
        proc = subprocess.Popen(
            [*EHCLI, "run", str(path), "--out", "out"],
            cwd=tmp_path,
            stdin=subprocess.DEVNULL,
            stdout=follower,
            stderr=follower,
            env=env(paced),
        )
        os.close(follower)
        chunks = read_terminal(leader, proc)
        assert proc.wait(timeout=120) == 0, chunks
    finally:
        os.close(leader)
    text = "".join(data for _, data in chunks)
    # tqdm redraws its line: carriage return, then cases, percent and bar
    draws = [part for part in re.split(r"[\r\n]", text) if "%|" in part]
    assert_moves_inside_the_batch(counts(draws))
    assert re.search(r"samples/s, (\d+:)?\d\d:\d\d left", text), text
    assert re.search(r"(^|[\r\n])24/24 cases in \d+ s, [\d.]+ cases/s", text), text
    assert "results: out/" in text
    # drawn while the batch ran: the first partial bar came well before the last one
    times = [t for t, data in chunks if INSIDE.search(data)]
    ends = [t for t, data in chunks if "24/24 cases" in data]
    assert times and ends and ends[-1] - times[0] > 0.5, chunks


def test_resumed_run_counts_the_stored_cases(write_experiment, cli, tmp_path, monkeypatch):

    path = write_experiment(one_batch_doc(2.0))
    args = ["--out", tmp_path / "run", "--batch-size", 8]
    restore = interrupt_second_batch(monkeypatch)
    assert cli("run", path, *args).exit_code == 130
    restore()
    monkeypatch.setenv("EHCLI_PROGRESS_INTERVAL", "0.2")
    result = cli("run", path, *args, "--resume")
    assert result.exit_code == 0, result.output
    lines = [line for line in result.stderr.splitlines() if line.startswith("progress: ")]
    assert lines[0] == "progress: 8/24 cases (33%) already stored", lines
    updates = counts(lines)
    assert len(updates) >= 2 and updates[-1][:2] == (24, 24), lines
    assert [done for done, _, _ in updates] == sorted(done for done, _, _ in updates)
    assert all(done >= 8 and percent >= 33 for done, _, percent in updates), lines
    assert re.fullmatch(
        r"progress: 24/24 cases in \d+ s, [\d.]+ cases/s \(8 were stored\)", lines[-1]
    )
    assert "resumed: 8 case(s) were already stored" in result.output


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


class Terminal:
    """A stream that says it is a terminal, and keeps what was written."""

    def __init__(self, tty):
        self.tty, self.text = tty, ""

    def isatty(self):
        return self.tty

    def write(self, text):
        self.text += text

    def flush(self):
        pass


@pytest.mark.parametrize("tty", [True, False])
def test_updates_at_least_every_second_or_few_seconds_and_rate_and_time_left(tty):
    # the defaults: a bar redrawn up to 5 times a second, a plain line every few seconds
    assert BAR_INTERVAL <= 1.0 and LOG_INTERVAL <= 5.0
    clock, stream = Clock(), Terminal(tty)
    progress = Progress(4, stream=stream, clock=clock, interval=LOG_INTERVAL)
    progress.begin(4000, done=1, done_samples=1000)
    shown = []
    for step in range(1, 31):  # the engine's quarter-second reports of batch 0 (3 cases)
        clock.now += 0.25
        before = len(stream.text)
        progress.advance(0, 100 * step)
        if len(stream.text) > before:
            shown.append(clock.now)
    gaps = [b - a for a, b in zip([100.0, *shown], shown, strict=False)]
    assert shown and max(gaps) <= (1.0 if tty else 5.0), gaps
    # 3000 samples × cases since the first report, 400 a second: 0 s left at 100 %
    assert re.search(r"1/4 cases[ (]+\d+%.*400 samples/s, 00:0\d left", stream.text), stream.text
    clock.now += 0.25
    progress.finish_batch(0, 3, 3000)
    progress.close()
    last = stream.text.splitlines()[-1]
    assert "4/4 cases in 8 s, 0.387 cases/s (1 were stored)" in last, last
