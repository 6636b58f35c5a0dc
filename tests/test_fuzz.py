"""A seeded sample of tools/fuzz.py's bad inputs through the real CLI (``make fuzz``: all).

Each must exit 2 with one line naming the file and key or column, no
traceback, nothing written, within 10 s of CPU time and 1 GB (limits of the child
process, which a busy machine does not change: no wall-clock limit). Subprocesses, not
CliRunner: a traceback or a warning on stderr is what a user would see.
"""

import functools
import importlib.util
import os
import random
import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO

_spec = importlib.util.spec_from_file_location("ehcli_fuzz", REPO / "tools" / "fuzz.py")
assert _spec is not None and _spec.loader is not None
fuzz = importlib.util.module_from_spec(_spec)
sys.modules["ehcli_fuzz"] = fuzz  # dataclasses look their module up
_spec.loader.exec_module(fuzz)

#: How many of the suite's inputs ``make test`` runs.
SAMPLE = 100


@functools.cache
def mutations():
    return fuzz.generate(16)


def test_the_suite_is_as_large_as_promised():
    recordings = [m for m in mutations() if m.kind.startswith("rec-")]
    assert len(mutations()) - len(recordings) >= 500
    assert len(recordings) >= 100
    assert any(m.command == "run" for m in mutations())


def test_the_unmutated_recordings_replay(tmp_path):
    """The bases are good: a mutation's refusal is the mutation's doing."""
    rng = random.Random(0)
    frame = fuzz.small_frame(rng)
    source = sorted(fuzz.DATA.glob("vtnsi_Act_*.txt"))[0]
    head = "".join(source.read_text(encoding="utf-8").splitlines(keepends=True)[:400])
    cases = [
        ("good.csv", frame.to_csv(index=False).encode(), fuzz.SMALL),
        ("good.parquet", fuzz.parquet_bytes(frame), fuzz.SMALL),
        (source.name, head.encode(), fuzz.VTNSI),
    ]
    for name, data, replay in cases:
        folder = tmp_path / name.replace(".", "_")
        folder.mkdir()
        (folder / name).write_bytes(data)
        (folder / "replay.toml").write_bytes(fuzz.replay_experiment(name, replay))
        result = subprocess.run(
            [sys.executable, "-m", "ehcli", "validate", "replay.toml"],
            cwd=folder,
            capture_output=True,
            text=True,
        )
        assert result.returncode == 0, (name, result.stderr)


#: The families of issue 26 item 6, with at least how many of each ``make fuzz`` makes.
INPUT_FAULTS = {
    "unicode-digits": 40,
    "set-newline": 30,
    "deep-keys": 40,
    "rec-datetime": 8,
    "sparse": 1,
    "rec-sparse": 12,
}


def test_the_input_fault_families_are_there_through_validate_and_run():
    for kind, least in INPUT_FAULTS.items():
        family = [m for m in mutations() if m.kind == kind]
        assert len(family) >= least, kind
        if len(family) > 1:
            assert {m.command for m in family} == {"validate", "run"}, kind


def test_the_seeded_sample_has_every_kind():
    sample = fuzz.seeded_sample(mutations(), SAMPLE, 16)
    assert len(sample) == SAMPLE and len({id(m) for m in sample}) == SAMPLE
    assert {m.kind for m in sample} == {m.kind for m in mutations()}
    assert [m.label for m in sample] == [m.label for m in fuzz.seeded_sample(mutations(), 100, 16)]


def test_the_damaged_stores_are_read_by_every_reader(tmp_path):
    """Issue 26 item 5: a family of its own, and its base is sound (every reader reads it)."""
    stores = [m for m in mutations() if m.kind.startswith("store-")]
    assert len(stores) >= 150
    assert {m.command for m in stores} == {
        "plot",
        "export",
        "identify",
        "compare",
        "runs",
        "report",
    }
    fuzz._write(tmp_path, fuzz.good_store())
    for reader in fuzz.READERS:
        command = [sys.executable, "-m", "ehcli", *fuzz.reader_args(reader)]
        result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True)
        assert result.returncode == 0, (reader, result.stderr)


def test_a_seeded_sample_is_refused_cleanly():
    sample = fuzz.seeded_sample(mutations(), SAMPLE, 16)
    counts, failures = fuzz.run_all(sample, max(2, os.cpu_count() or 2), report=lambda _: None)
    assert sum(counts.values()) == SAMPLE
    assert not failures, "\n".join(
        f"{m.kind} [{m.command}] {m.label}: {problem}" for m, problem in failures[:10]
    )


def test_the_fuzz_tool_reports_counts(capsys):
    assert fuzz.main(["--sample", "3", "--jobs", "2"]) == 0
    out = capsys.readouterr().out
    assert "refused cleanly" in out and "checked, 0 failed" in out
    assert Path(fuzz.__file__).name == "fuzz.py"
