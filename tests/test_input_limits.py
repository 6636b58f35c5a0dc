"""Issue 26, item 6: inputs refused at validate (and at the start of run) in one line
naming the key or column, exit 2, no traceback, nothing written; and what would cost
memory (a key's parts, a file's size) bounded before it is spent."""

import resource
import subprocess

import numpy as np
import pandas as pd
import pytest
import tomli_w

from ehcli.config.limits import MAX_KEY_PARTS, MAX_RECORDING_BYTES
from tests.conftest import EHCLI, base_experiment
from tests.test_cli_errors import assert_clean_refusal

COMMANDS = ["validate", "run"]

#: Address space [bytes] and CPU time [s] of a CLI child that must refuse a big input
#: before spending memory on it (limits of the child: a busy machine does not change them).
MEMORY, CPU = 1 << 30, 20


def _limited():
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))
    resource.setrlimit(resource.RLIMIT_CPU, (CPU, CPU))


def run_limited(folder, *args):
    """``ehcli ARGS`` in ``folder``, as a child held to MEMORY and CPU."""
    return subprocess.run(
        [*EHCLI, *map(str, args)],
        cwd=folder,
        capture_output=True,
        text=True,
        preexec_fn=_limited,
    )


def assert_refused_in_a_child(result, folder, *fragments):
    """What assert_clean_refusal checks, of a subprocess."""
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr[-2000:]
    assert "Traceback" not in result.stderr and len(lines) == 1, result.stderr[-2000:]
    assert lines[0].startswith("error: ")
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    assert not (folder / "results").exists()


# -- [output] timeseries = "first N" ----------------------------------------------------------


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("digits", ["³", "٣", "３", "1²"])
def test_first_n_takes_ascii_digits_only(write_experiment, cli, tmp_path, command, digits):
    # "first ³" passed validate (str.isdigit) and raised ValueError in int() at run time,
    # leaving .partial; "first ٣" ran as "first 3"
    path = write_experiment(base_experiment(output={"timeseries": f"first {digits}"}))
    result = cli(command, path)
    assert_clean_refusal(result, tmp_path, "exp.toml", "[output] timeseries", "0-9")
    assert not list(tmp_path.glob("results/.*.partial"))


def test_first_n_in_ascii_digits_is_taken(write_experiment, cli):
    path = write_experiment(base_experiment(output={"timeseries": " first  2 "}))
    assert cli("validate", path).exit_code == 0


# -- --set with a line break ------------------------------------------------------------------


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize(
    "override, shown",
    [
        ("controller.K3=2e-11\nplant.m=-1", "a line break"),  # the second line was dropped
        ("controller.K3=2e-11\r", "a line break"),
        ("controller.velocity=kalman\u2028x", "a line break"),
        ("controller.\nK3=2e-11", "a line break"),
        ("controller.velocity=kal\x00man", "U+0000"),
        ("controller.velocity=kal\x1bman", "U+001B"),
    ],
)
def test_a_set_with_a_line_break_is_refused(
    write_experiment, cli, tmp_path, command, override, shown
):
    path = write_experiment(base_experiment())
    result = cli(command, path, "--set", override)
    assert_clean_refusal(result, tmp_path, "--set", shown, "one key=value on one line")


def test_a_set_may_hold_a_tab(write_experiment, cli):
    path = write_experiment(base_experiment())
    result = cli("validate", path, "--set", "controller.K3 =\t2e-11")
    assert result.exit_code == 0, result.output


# -- dotted keys of many parts ----------------------------------------------------------------


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize(
    "line",
    [
        ".".join(["a"] * 20_000) + " = 1",  # 40 kB: 2.4 GB in TOML's parser
        "[" + ".".join(["t"] * 20_000) + "]",
        "[[" + ".".join(["t"] * 20_000) + "]]",
        "zz = { " + " . ".join(['"q.r"'] * 20_000) + " = 1 }",
    ],
    ids=["key", "header", "array-header", "inline"],
)
def test_a_dotted_key_of_many_parts_is_refused_before_it_parses(
    write_experiment, tmp_path, command, line
):
    path = write_experiment(base_experiment())
    path.write_text(path.read_text() + line + "\n")
    result = run_limited(tmp_path, command, path.name)
    assert_refused_in_a_child(
        result, tmp_path, "exp.toml", f"a dotted key of more than {MAX_KEY_PARTS} parts", "nested"
    )


def test_a_dotted_key_of_as_many_parts_as_nesting_allows_parses(write_experiment, cli, tmp_path):
    # the bound is the nesting bound: a key of MAX_KEY_PARTS parts is the schema's to refuse
    path = write_experiment(base_experiment())
    key = ".".join(["controller", *["a"] * (MAX_KEY_PARTS - 1)])
    path.write_text(path.read_text() + f"{key} = 1\n")
    result = cli("validate", path)
    assert result.exit_code == 2 and "dotted key" not in result.output, result.output


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize(
    "key", [".".join(["a"] * 20_000), ".".join(['"a"'] * 20_000), "sweep.grid." + "x." * 9000]
)
def test_a_set_of_a_dotted_key_of_many_parts_is_refused(write_experiment, tmp_path, command, key):
    path = write_experiment(base_experiment())
    result = run_limited(tmp_path, command, path.name, "--set", f"{key}=1")
    assert_refused_in_a_child(result, tmp_path, "--set", "a dotted key of")


def test_a_swept_dotted_key_of_many_parts_is_refused(write_experiment, cli, tmp_path):
    path = write_experiment(base_experiment(sweep={"grid": {"controller." + "a." * 500: [1, 2]}}))
    assert_clean_refusal(cli("validate", path), tmp_path, "exp.toml", "a dotted key of")


# -- file sizes: stat before read -------------------------------------------------------------


def test_a_sparse_experiment_file_is_refused_unread(tmp_path, cli, monkeypatch):
    # its size is its stat's: no byte of it is read (it read 16 MB before saying so)
    import pathlib

    path = tmp_path / "big.toml"
    with path.open("wb") as handle:
        handle.truncate(300 * 2**20)
    opened, real = [], pathlib.Path.open
    monkeypatch.setattr(
        pathlib.Path, "open", lambda self, *a, **k: opened.append(self.name) or real(self, *a, **k)
    )
    assert_clean_refusal(cli("validate", path.name), tmp_path, "big.toml", "larger than 16 MB")
    assert "big.toml" not in opened


def replay_doc(file, **replay):
    return {
        "experiment": {"name": "rp", "source": "replay", "sample_rate": 250.0},
        "replay": {"file": file, **replay},
        "plant": {"m": 24.0, "k": 0.0, "b": 0.0},
        "reference": {"kind": "constant", "offset": 0.0},
        "controller": {"model": "pi"},
    }


SMALL = {"time": {"column": "t"}, "position": {"column": "x"}}


def frame(n=60):
    t = np.arange(n) / 250.0
    return pd.DataFrame({"t": t, "x": 1e-3 * np.sin(2 * np.pi * t)})


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("name", ["sparse.csv", "sparse.parquet", "sparse.tsv"])
def test_a_sparse_recording_is_refused_unread(tmp_path, command, name):
    # 300 MB of holes took 2.3 GB in pandas before "0 data row(s)"
    with (tmp_path / name).open("wb") as handle:
        handle.truncate(300 * 2**20)
    (tmp_path / "rp.toml").write_text(tomli_w.dumps(replay_doc(name, **SMALL)))
    result = run_limited(tmp_path, command, "rp.toml")
    limit = f"larger than the {MAX_RECORDING_BYTES // 2**20} MB a recording may be"
    assert_refused_in_a_child(result, tmp_path, name, "300 MB", limit)


def test_a_parquet_recording_that_decodes_too_large_is_refused(tmp_path, monkeypatch, cli):
    # a compressed file may decode to much more than it holds: its footer says how much
    import ehcli.config.recording as recording

    zeros = np.zeros(400_000)
    pd.DataFrame({"t": zeros, "x": zeros}).to_parquet(tmp_path / "rec.parquet")
    assert (tmp_path / "rec.parquet").stat().st_size < 2**20  # 6.4 MB of doubles, compressed
    (tmp_path / "rp.toml").write_text(tomli_w.dumps(replay_doc("rec.parquet", **SMALL)))
    monkeypatch.setattr(recording, "MAX_RECORDING_BYTES", 2**20)
    result = cli("validate", "rp.toml")
    assert_clean_refusal(
        result, tmp_path, "rec.parquet", "MB decoded (400000 rows), larger than the 1 MB"
    )


@pytest.mark.parametrize("command", COMMANDS)
def test_a_text_recording_with_nul_bytes_is_refused_unparsed(tmp_path, cli, command):
    text = frame().to_csv(index=False).encode()
    (tmp_path / "rec.csv").write_bytes(text[:30] + b"\0" * 1000 + text[30:])
    (tmp_path / "rp.toml").write_text(tomli_w.dumps(replay_doc("rec.csv", **SMALL)))
    result = cli(command, "rp.toml")
    assert_clean_refusal(result, tmp_path, "rec.csv", "a NUL byte at byte 30", "UTF-8")


# -- recorded columns that hold no numbers ----------------------------------------------------


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize(
    "values, what",
    [
        (pd.date_range("2024-01-01", periods=60, freq="h"), "dates and times"),
        (pd.date_range("2024-01-01", periods=60, freq="h", tz="UTC"), "dates and times"),
        (pd.to_timedelta(np.arange(60), unit="s"), "durations"),
        (np.arange(60) % 2 == 0, "booleans"),
    ],
    ids=["datetime", "datetime-tz", "timedelta", "bool"],
)
def test_a_column_of_no_numbers_mapped_as_a_signal_is_refused(tmp_path, cli, command, values, what):
    # a datetime column as position ran: meas.x 3.6e10 m (nanoseconds)
    data = frame()
    data["x"] = values
    data.to_parquet(tmp_path / "rec.parquet")
    (tmp_path / "rp.toml").write_text(tomli_w.dumps(replay_doc("rec.parquet", **SMALL)))
    result = cli(command, "rp.toml")
    assert_clean_refusal(result, tmp_path, "rec.parquet", "'x' ([replay] position)", what, " m")


def test_a_datetime_time_column_is_refused(tmp_path, cli):
    data = frame()
    data["t"] = pd.date_range("2024-01-01", periods=60, freq="4ms")
    data.to_parquet(tmp_path / "rec.parquet")
    (tmp_path / "rp.toml").write_text(tomli_w.dumps(replay_doc("rec.parquet", **SMALL)))
    result = cli("validate", "rp.toml")
    assert_clean_refusal(result, tmp_path, "'t' ([replay] time)", "dates and times", "in s")


# -- a recording shorter than one sample period -----------------------------------------------


@pytest.mark.parametrize("command", COMMANDS)
def test_a_dense_time_column_names_itself_not_metrics_start(tmp_path, cli, command):
    # time in µs read as s: 60 rows span 0.24 ms, less than a 4 ms period; the error named
    # [metrics] start ("must be below the duration, 0 s")
    data = frame()
    data["t"] *= 1e-3
    data.to_csv(tmp_path / "rec.csv", index=False)
    (tmp_path / "rp.toml").write_text(tomli_w.dumps(replay_doc("rec.csv", **SMALL)))
    result = cli(command, "rp.toml")
    assert_clean_refusal(
        result, tmp_path, "rec.csv", "'t' ([replay] time)", "less than one sample period"
    )
    assert "[metrics]" not in result.stderr


def test_a_recording_rate_too_high_names_its_sample_rate(tmp_path, cli):
    frame().to_csv(tmp_path / "rec.csv", index=False)
    replay = {"sample_rate": 1e6, "position": {"column": "x"}}
    (tmp_path / "rp.toml").write_text(tomli_w.dumps(replay_doc("rec.csv", **replay)))
    result = cli("validate", "rp.toml")
    assert_clean_refusal(result, tmp_path, "[replay] sample_rate (1e+06 Hz)", "sample period")


def test_the_bounds_leave_a_good_recording_alone(tmp_path, cli):
    frame().to_csv(tmp_path / "rec.csv", index=False)
    frame().to_parquet(tmp_path / "rec.parquet")
    for name in ("rec.csv", "rec.parquet"):
        (tmp_path / "rp.toml").write_text(tomli_w.dumps(replay_doc(name, **SMALL)))
        result = cli("validate", "rp.toml")
        assert result.exit_code == 0, result.output


# -- siblings: other parses of digits ---------------------------------------------------------


@pytest.mark.parametrize("unit, taken", [("m^2", True), ("m^٢", False), ("Pa^0.5", True)])
def test_a_unit_power_is_in_the_digits_0_9(unit, taken):
    # the pattern's \d took any script's digits: a description "area, m^٢" gave a unit
    from pydantic import Field

    from ehcli.config.units import field_unit

    assert field_unit(Field(description=f"area, {unit}"))[0] == (unit if taken else "")
