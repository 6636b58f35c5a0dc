"""Friction identified from position and pressure (paper eq. 4), against the known truth."""

import tomllib

import pytest

from tests.conftest import REPO


def test_identification_recovers_the_simulated_friction(cli, tmp_path, write_experiment):
    # fig14: C2 under Karnopp-Stribeck friction (Fs = 200 N, Fc = 131 N), with sensor noise
    doc = tomllib.loads((REPO / "experiments/paper/fig14-c2.toml").read_text())
    path = write_experiment(doc, "fig14.toml")
    assert cli("run", path, "--out", tmp_path / "run").exit_code == 0
    written = tmp_path / "fit.toml"
    result = cli("identify", "friction", tmp_path / "run", "--write-toml", written)
    assert result.exit_code == 0, result.output
    print(result.output)
    assert "[friction]" not in result.output, "the table goes to its file, not into the report"
    table = tomllib.loads(written.read_text())["friction"]
    assert table["model"] == "karnopp-stribeck"
    assert table["Fc"] == pytest.approx(131.0, rel=0.10)
    assert table["Fs"] == pytest.approx(200.0, rel=0.15)
    assert "95% CI" in result.output
    assert (tmp_path / "run" / "friction-identification.png").stat().st_size > 10_000


def test_identification_from_an_experiment_file_and_bad_targets(cli, tmp_path, write_experiment):
    doc = tomllib.loads((REPO / "experiments/paper/fig14-c2.toml").read_text())
    doc["friction"] = {"model": "none"}
    doc["experiment"]["duration"] = 4.0
    doc["metrics"]["start"] = 1.0
    result = cli(
        "identify",
        "friction",
        write_experiment(doc, "nofriction.toml"),
        "-o",
        tmp_path / "scatter.png",
    )
    assert result.exit_code == 0, result.output
    fc = float(result.output.splitlines()[2].split()[1])
    assert abs(fc) < 20.0, "no friction in the plant: the fitted Coulomb force is near zero"
    assert cli("identify", "friction", tmp_path / "nowhere").exit_code == 2
