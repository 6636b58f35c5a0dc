"""Strict values, bounded sweeps and hardened reading (issue 16 items 4, 5 and 7).

Every test here failed before its fix (said per test): a traceback, a wrong
value accepted, a multi-line error, or a sweep expanded to be counted.
"""

import os
import subprocess
import time
import zlib

import numpy as np
import pandas as pd
import pytest

from ehcli.config import load_experiment
from ehcli.config.limits import MAX_CASES
from tests.conftest import EHCLI, base_experiment
from tests.test_cli_errors import assert_clean_refusal


def refused(cli, tmp_path, path, *fragments, command="validate"):
    result = cli(command, path)
    assert_clean_refusal(result, tmp_path, *fragments)
    return result.stderr


@pytest.mark.parametrize(
    "tables, fragments",
    [
        # lax pydantic turned these into 1.0, 1.0, 2e-11 and True (accepted before)
        ({"experiment": {"duration": True}}, ["[experiment] duration", "boolean"]),
        ({"controller": {"K3": True}}, ["[controller] K3", "boolean"]),
        ({"controller": {"K3": "2e-11"}}, ["[controller] K3", "string"]),
        (
            {"controller": {"friction_feedforward": "yes"}},
            ["friction_feedforward", "true or false"],
        ),
        ({"reference": {"amplitude": "131"}}, ["[reference] amplitude", "string"]),
        ({"experiment": {"seed": 1.0}}, ["[experiment] seed", "integer"]),
        # NaN and inf passed wherever a field had no bound (plant.m = inf ran "ok")
        ({"plant": {"m": float("inf")}}, ["[plant] m", "finite"]),
        ({"controller": {"K3": float("nan")}}, ["[controller] K3", "finite"]),
        ({"reference": {"offset": float("-inf")}}, ["[reference] offset", "finite"]),
        # schema-valid extremes: OverflowError or LinAlgError at run time before
        ({"sensors": {"position_noise": 1e308}}, ["[sensors] position_noise", "1"]),
        ({"reference": {"frequency": 1e308}}, ["[reference] frequency", "Nyquist"]),
        ({"experiment": {"sample_rate": 1e-300}}, ["[experiment] sample_rate", "1"]),
        ({"controller": {"K3": 1e200}}, ["[controller] K3", "1e+30"]),
        ({"plant": {"a": 1e300}}, ["[plant] a", "1e+16"]),
        ({"experiment": {"seed": 2**63}}, ["[experiment] seed", "2^63"]),
        ({"experiment": {"duration": 1e5, "sample_rate": 1e6}}, ["[experiment] duration", "1e+08"]),
        ({"experiment": {"duration": 1e-6}}, ["[experiment] duration", "one sample"]),
    ],
    ids=lambda v: str(v)[:50],
)
def test_strict_values(write_experiment, cli, tmp_path, tables, fragments):
    refused(cli, tmp_path, write_experiment(base_experiment(**tables)), *fragments)


def test_an_integer_is_taken_for_a_float(write_experiment):
    doc = base_experiment(experiment={"duration": 1, "sample_rate": 1000})
    doc["reference"]["offset"] = 1000
    case = load_experiment(write_experiment(doc)).cases[0]
    assert case.config.experiment.duration == 1.0
    assert isinstance(case.config.reference.offset, float)


def test_a_low_sample_rate_is_checked_against_every_cutoff(write_experiment, cli, tmp_path):
    """sample_rate = 250 with the default 150 Hz velocity filter: refused at validate."""
    doc = base_experiment(experiment={"sample_rate": 250.0})
    del doc["controller"]["velocity_cutoff"]  # the default, 150 Hz
    refused(cli, tmp_path, write_experiment(doc), "velocity_cutoff", "Nyquist", "125 Hz")
    # the same through a sweep over the controller: every case's default is checked
    doc = base_experiment(experiment={"sample_rate": 250.0}, controller={"model": "pi"})
    doc["controller"] = {"model": "pi"}
    doc["sweep"] = {"grid": {"controller.model": ["pi", "alleyne-c1"]}}
    refused(cli, tmp_path, write_experiment(doc, "sweep.toml"), "case 1", "Nyquist")


def test_deep_nesting_and_huge_integers_are_one_line(tmp_path, cli):
    """RecursionError (1000 nested arrays, 1000-deep headers), int-string limit before."""
    texts = {
        "arrays.toml": "x = " + "[" * 1000 + "]" * 1000 + "\n",
        "headers.toml": "[" + ".".join(["a"] * 1000) + "]\n",
        "digits.toml": "[experiment]\nseed = " + "7" * 5000 + "\n",
        "inline.toml": "x = " + "{a = " * 500 + "1" + "}" * 500 + "\n",
    }
    for name, text in texts.items():
        (tmp_path / name).write_text(text)
        stderr = refused(cli, tmp_path, name, name)
        assert len(stderr) < 500, stderr


def test_a_utf8_bom_is_accepted(write_experiment, tmp_path, cli):
    """Was "invalid TOML at line 1, column 1"."""
    path = write_experiment(base_experiment())
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    result = cli("validate", path)
    assert result.exit_code == 0, result.stderr


def test_long_values_are_cut_in_the_error_line(write_experiment, tmp_path, cli):
    """A 100 kB value was echoed whole."""
    doc = base_experiment(controller={"model": "x" * 100_000})
    stderr = refused(cli, tmp_path, write_experiment(doc), "[controller] model")
    assert len(stderr) < 600
    doc = base_experiment(controller={"velocity": "y" * 3000})
    stderr = refused(cli, tmp_path, write_experiment(doc, "b.toml"), "[controller] velocity")
    assert len(stderr) < 600


def replay_doc(file, **replay):
    doc = base_experiment(
        experiment={"source": "replay", "sample_rate": 100.0},
        controller={"model": "pi"},
    )
    del doc["experiment"]["duration"]
    doc["controller"] = {"model": "pi"}
    doc["reference"] = {"kind": "constant", "offset": 0.0}
    doc["replay"] = {
        "file": file,
        "time": {"column": "t"},
        "position": {"column": "x"},
        **replay,
    }
    return doc


@pytest.mark.parametrize(
    "make, fragments",
    [
        (lambda d: (d / "folder").mkdir() or "folder", ["is a folder"]),
        (lambda d: os.mkfifo(d / "pipe.csv") or "pipe.csv", ["not a regular file"]),
        (lambda d: "/dev/zero", ["/dev/zero", "not a regular file"]),
        (lambda d: "a\0b.csv", ["[replay] file", "NUL"]),
        (lambda d: "n" * 300 + ".csv", ["[replay] file", "255"]),
    ],
    ids=["folder", "fifo", "dev-zero", "nul", "long-name"],
)
def test_replay_file_that_is_not_a_recording(write_experiment, tmp_path, cli, make, fragments):
    """A folder, FIFO or /dev/zero was "no such file"; NUL or a long name a traceback."""
    path = write_experiment(replay_doc(make(tmp_path)))
    refused(cli, tmp_path, path, *fragments, command="run")


def test_binary_parquet_column_is_one_line(write_experiment, tmp_path, cli):
    """UnicodeDecodeError traceback before."""
    frame = pd.DataFrame(
        {"t": np.arange(10) / 100.0, "x": [b"\xff\xfe" + bytes([i]) for i in range(10)]}
    )
    frame.to_parquet(tmp_path / "bin.parquet")
    path = write_experiment(replay_doc("bin.parquet"))
    refused(cli, tmp_path, path, "bin.parquet", "'x'", "binary", command="run")


def test_a_pandas_warning_is_not_mixed_into_the_error(write_experiment, tmp_path):
    """A ParserWarning (a two-character delimiter) added lines to the one-line error.

    As a subprocess: in-process, pytest captures the warning before stderr sees it.
    """
    (tmp_path / "rec.csv").write_text("t;;x\n0;;1\n0.01;;oops\n0.02;;3\n")
    path = write_experiment(replay_doc("rec.csv", delimiter=";;"))
    result = subprocess.run(
        [*EHCLI, "validate", str(path)], cwd=tmp_path, capture_output=True, text=True
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "Warning" not in result.stderr, result.stderr
    assert "rec.csv" in result.stderr and "oops" in result.stderr


def test_a_huge_sweep_is_counted_without_expanding(write_experiment, cli, tmp_path):
    """10^6 grid cases: validate took minutes and gigabytes (every case expanded)."""
    grid = {}
    grid["controller.K3"] = [float(v) for v in np.linspace(1e-11, 3e-11, 10)]
    grid["controller.rho_K"] = [float(v) for v in np.linspace(1e-8, 5e-8, 100)]
    grid["controller.Ka_pos0"] = [float(v) for v in np.linspace(5e-4, 7e-4, 100)]
    grid["controller.Ka_neg0"] = [float(v) for v in np.linspace(4e-4, 5e-4, 10)]
    doc = base_experiment(sweep={"grid": grid})
    path = write_experiment(doc)
    # CPU time of this process (validate runs in it), not wall time: a busy machine passes
    start = time.process_time()
    result = cli("validate", path)
    assert result.exit_code == 0, result.stderr
    assert "1000000 case(s)" in result.output
    assert time.process_time() - start < 5.0  # expanding every case took minutes
    experiment = load_experiment(path)
    assert len(experiment.cases) == 10**6
    last = experiment.cases[-1]
    assert last.index == 10**6 - 1 and last.values["controller.Ka_neg0"] == 5e-4


def test_a_sweep_over_the_cap_is_refused_fast(write_experiment, cli, tmp_path):
    """A 10^9-case grid (or random n at the schema's maximum x repeat) ran out of memory."""
    grid = {"controller.K3": [float(v) for v in np.linspace(1e-11, 2e-11, 1000)]}
    grid["controller.rho_K"] = [float(v) for v in np.linspace(1e-8, 5e-8, 1000)]
    grid["controller.Ka_pos0"] = [float(v) for v in np.linspace(5e-4, 7e-4, 1000)]
    path = write_experiment(base_experiment(sweep={"grid": grid}))
    start = time.process_time()  # CPU time of this process, where validate runs
    stderr = refused(cli, tmp_path, path, "[sweep]", "grid 1000 x 1000 x 1000", f"{MAX_CASES:.0e}")
    assert time.process_time() - start < 2.0, stderr
    doc = base_experiment(
        sweep={
            "repeat": 100,
            "random": {
                "n": 10_000_000,
                "controller.K3": {"dist": "normal", "mean": 2e-11, "relative": 0.1},
            },
        }
    )
    refused(cli, tmp_path, write_experiment(doc, "random.toml"), "[sweep]", "random 10000000")


def test_lazy_cases_equal_the_expanded_ones(write_experiment):
    """Case i built alone is case i of the full expansion (values, seeds, order)."""
    doc = base_experiment(
        sweep={
            "grid": {"controller.K3": [1e-11, 2e-11, 3e-11], "controller.rho_K": [0.0, 5e-8]},
            "zip": {"controller.Ka_pos0": [6e-4, 5e-4], "controller.Ka_neg0": [4.5e-4, 4e-4]},
            "random": {
                "n": 3,
                "seed": 5,
                "plant.a": {"dist": "normal", "mean": 1.5e10, "relative": 0.05},
            },
            "repeat": 2,
        }
    )
    experiment = load_experiment(write_experiment(doc))
    sweep = experiment.config.sweep
    points = list(sweep.points())
    assert len(points) == sweep.count() == len(experiment.cases) == 3 * 2 * 2 * 3 * 2
    # the order itertools.product x zip x draws x repeat gave before
    import itertools

    # plant.a's own stream, block 0 of 1024 draws (ehcli.config.sweeps.draw_column)
    stream = np.random.SeedSequence(5, spawn_key=(zlib.crc32(b"plant.a"), 0))
    draws = np.random.default_rng(stream).normal(1.5e10, 0.05 * 1.5e10, 1024)[:3]
    expected = []
    for k3, rho in itertools.product([1e-11, 2e-11, 3e-11], [0.0, 5e-8]):
        for pos, neg in [(6e-4, 4.5e-4), (5e-4, 4e-4)]:
            for a in draws:
                for r in range(2):
                    expected.append(
                        (
                            {
                                "controller.K3": k3,
                                "controller.rho_K": rho,
                                "controller.Ka_pos0": pos,
                                "controller.Ka_neg0": neg,
                                "plant.a": float(a),
                            },
                            r,
                        )
                    )
    assert points == expected
    for index in (0, 7, len(points) - 1):
        assert sweep.point(index) == expected[index]
        assert experiment.cases[index].index == index
