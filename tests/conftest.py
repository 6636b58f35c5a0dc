"""Shared helpers: write small experiment files and run them in-process or as the CLI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import tomli_w
from click.testing import CliRunner

from ehcli.cli import main

REPO = Path(__file__).resolve().parents[1]
#: The tracking metrics every run stores, in cases.parquet's order.
METRICS = [
    "rms_error",
    "max_error",
    "phase_lag_deg",
    "gain_ratio",
    "settled_rms_error",
    "u_rms",
    "saturation_fraction",
    "relative_rms_error",
    "error_growth",
    "peak_error",
]
EHCLI = [sys.executable, "-m", "ehcli"]


def base_experiment(**tables) -> dict:
    """A short C2 experiment without friction or noise; tables override whole keys."""
    doc = {
        "experiment": {
            "name": "t",
            "duration": 1.0,
            "sample_rate": 1000.0,
            "substeps": 10,
            "seed": 3,
        },
        "friction": {"model": "none"},
        "reference": {
            "kind": "sine",
            "offset": 1000.0,
            "amplitude": 131.0,
            "frequency": 1.0,
            "start": 0.2,
        },
        "controller": {
            "model": "alleyne-c2",
            "K3": 2.0e-11,
            "rho_K": 5.0e-8,
            "Ka_pos0": 6.0e-4,
            "Ka_neg0": 4.5e-4,
            "velocity_cutoff": 70.0,
            "pressure_cutoff": 0.0,
        },
    }
    for name, table in tables.items():
        doc.setdefault(name, {}).update(table)
    return doc


@pytest.fixture
def write_experiment(tmp_path):
    """Write a dict as an experiment file in tmp_path; returns its path."""

    def write(doc: dict, name: str = "exp.toml") -> Path:
        path = tmp_path / name
        path.write_text(tomli_w.dumps(doc))
        return path

    return write


@pytest.fixture
def cli(tmp_path, monkeypatch):
    """Run ``ehcli ARGS`` in-process from tmp_path; returns click's Result."""
    monkeypatch.chdir(tmp_path)

    def invoke(*args):
        return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)

    return invoke


def cases_of(run_dir) -> pd.DataFrame:
    """A run's cases.parquet without its ``run_id`` column: what two runs of the same
    cases have in common (each run has an id of its own)."""
    return pd.read_parquet(Path(run_dir) / "cases.parquet").drop(columns="run_id")


def run_cli(*args, cwd=None) -> subprocess.CompletedProcess:
    """Run ehcli as a real subprocess."""
    return subprocess.run(
        [*EHCLI, *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=300
    )


def interrupt_second_batch(monkeypatch):
    """Make the second batch of the next run raise KeyboardInterrupt (Ctrl-C mid-run).

    Returns a function that puts the real batch back, for the resume.
    """
    from ehcli.run import batch

    real, calls = batch.simulate_batch, []

    def second_batch_interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(batch, "simulate_batch", second_batch_interrupted)
    return lambda: monkeypatch.setattr(batch, "simulate_batch", real)
