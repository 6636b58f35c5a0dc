"""Bad input: one line on stderr naming the file, table and key; exit 2; nothing written."""

import sys
from pathlib import Path

import pytest

from tests.conftest import base_experiment, run_cli


def assert_clean_refusal(result, tmp_path, *fragments):
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    assert not (tmp_path / "results").exists(), "nothing may be written"


@pytest.mark.parametrize("command", ["run", "validate", "tune"])
def test_a_folder_for_the_file_is_one_line(cli, tmp_path, command):
    (tmp_path / "experiments").mkdir()
    result = cli(command, tmp_path / "experiments")
    assert_clean_refusal(result, tmp_path, "is a folder, not an experiment file")


def test_missing_file(cli, tmp_path):
    result = cli("run", "nope.toml")
    assert_clean_refusal(result, tmp_path, "nope.toml", "no such file")


def test_invalid_toml(cli, tmp_path):
    (tmp_path / "bad.toml").write_text("[experiment\nname = 1\n")
    assert_clean_refusal(cli("run", "bad.toml"), tmp_path, "bad.toml", "invalid TOML", "line 1")


@pytest.mark.parametrize(
    "tables, fragments",
    [
        ({"plant": {"mass": 24.0}}, ["[plant] mass", "unknown key", "allowed:", "c_neg"]),
        ({"controller": {"K33": 1.0}}, ["[controller] K33", "unknown key", "rho_K"]),
        ({"bogus": {"x": 1}}, ["unknown table [bogus]"]),
        ({"experiment": {"duration": "long"}}, ["[experiment] duration", "valid number"]),
        ({"experiment": {"substeps": 2.5}}, ["[experiment] substeps"]),
        ({"plant": {"m": -1.0}}, ["[plant] m", "greater than 0", "-1.0"]),
        ({"controller": {"K3": -1e-11}}, ["[controller] K3", "greater than 0"]),
        ({"sensors": {"pressure_noise": -5.0}}, ["[sensors] pressure_noise"]),
        ({"reference": {"kind": "triangle"}}, ["[reference] kind", "triangle"]),
        ({"metrics": {"start": 5.0}}, ["[metrics] start", "duration"]),
        (
            {"controller": {"velocity": "kalman"}, "estimator": {"model": "none"}},
            ["[controller] velocity", "[estimator] model"],
        ),
        ({"estimator": {"model": "kalmanish"}}, ["[estimator] model", "kalmanish"]),
        ({"estimator": {"bandwidth": 0.0}}, ["[estimator] bandwidth", "greater than 0"]),
        ({"friction": {"model": "karnopp-stribeck", "Fc": 300.0}}, ["[friction]", "Fs"]),
        ({"sweep": {"grid": {"controller.K3": []}}}, ["[sweep] grid", "empty list"]),
        (
            {"friction": {"model": "none", "lugre": {"sigma9": 1.0}}},
            ["[friction.lugre] sigma9", "unknown key", "sigma0"],
        ),
        (
            {"friction": {"model": "none", "stickum": {"Fs": 1.0}}},
            ["[friction.stickum]", "unknown friction 'stickum'"],
        ),
        (
            {"sweep": {"grid": {"controller.K3": [1e-11, -1.0]}}},
            ["case 1", "controller.K3=-1.0", "[controller] K3", "greater than 0"],
        ),
    ],
    ids=lambda v: str(v)[:40],
)
def test_invalid_values_name_file_table_and_key(write_experiment, cli, tmp_path, tables, fragments):
    path = write_experiment(base_experiment(**tables))
    assert_clean_refusal(cli("run", path), tmp_path, path.name, *fragments)
    assert cli("validate", path).exit_code == 2


def test_missing_table(write_experiment, cli, tmp_path):
    doc = base_experiment()
    del doc["controller"]
    assert_clean_refusal(cli("run", write_experiment(doc)), tmp_path, "missing table [controller]")


@pytest.mark.parametrize("kind, key", [("controller", "controller"), ("friction", "friction")])
def test_unknown_plugin_lists_installed_ones(write_experiment, cli, tmp_path, kind, key):
    path = write_experiment(base_experiment(**{key: {"model": "nonesuch"}}))
    expected = "alleyne-c2" if kind == "controller" else "karnopp-stribeck"
    assert_clean_refusal(
        cli("run", path), tmp_path, f"unknown {kind} 'nonesuch'", "installed:", expected
    )


@pytest.mark.parametrize(
    "override, fragments",
    [
        ("plant.c_neg", ["expected dotted.key=value"]),
        ("K3=1", ["must name its table"]),
        ("plant.c_neg=fast", ["[plant] c_neg", "'fast'"]),
        ("friction.model=nonesuch", ["unknown friction 'nonesuch'"]),
    ],
)
def test_bad_overrides(write_experiment, cli, tmp_path, override, fragments):
    path = write_experiment(base_experiment())
    assert_clean_refusal(cli("run", path, "--set", override), tmp_path, *fragments)


def test_overrides_are_read_as_toml_else_string(write_experiment, cli, tmp_path):
    path = write_experiment(base_experiment(experiment={"duration": 0.05}))
    result = cli("validate", path, "--set", "plant.c_neg=6e9", "--set", "friction.model=none")
    assert result.exit_code == 0, result.output


def test_real_process_prints_no_traceback(write_experiment, tmp_path):
    path = write_experiment(base_experiment(plant={"m": "heavy"}))
    proc = run_cli("run", path, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "[plant] m" in proc.stderr
    assert not (tmp_path / "results").exists()


def test_the_resume_command_calls_ehcli_as_it_was_run(tmp_path, monkeypatch):
    # `ehcli` when the one on the PATH is this one; else the path it ran by
    # (.venv/bin/ehcli without the venv active); `ehcli` for python -m ehcli
    from ehcli.run import options

    program = tmp_path / "venv" / "bin" / "ehcli"
    program.parent.mkdir(parents=True)
    program.write_text("")

    def resume_line():
        return options.RunOptions(Path("e.toml"), Path("out")).resume_command()

    monkeypatch.setattr(sys, "argv", [str(program), "run"])
    monkeypatch.setattr(options.shutil, "which", lambda name: None)
    assert resume_line() == f"{program} run e.toml --out out --resume"
    monkeypatch.setattr(options.shutil, "which", lambda name: str(program))
    assert resume_line() == "ehcli run e.toml --out out --resume"
    other = tmp_path / "elsewhere" / "ehcli"  # another install first on the PATH
    other.parent.mkdir()
    other.write_text("")
    monkeypatch.setattr(options.shutil, "which", lambda name: str(other))
    assert resume_line() == f"{program} run e.toml --out out --resume"
    monkeypatch.setattr(sys, "argv", ["/x/ehcli/__main__.py", "run"])
    assert resume_line() == "ehcli run e.toml --out out --resume"
