"""The template's plugins: installed and listed by ehcli, conforming, and running.

Like the plugins, the tests import ``ehcli.api`` only; the conformance suite
takes the classes themselves.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from ehcli_plugin_template.controller import PressureFeedback
from ehcli_plugin_template.dahl import DahlFriction

from ehcli.api import (
    API_VERSION,
    FrictionModel,
    check_controller,
    check_friction_model,
    stack_params,
)

PLUGINS = {
    ("template-pressure", "controller"),
    ("template-dahl", "friction"),
}


def ehcli(*args: object, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "ehcli", *map(str, args)],
        capture_output=True,
        text=True,
        check=check,
    )


def test_installed_and_listed_ok_by_ehcli_plugins() -> None:
    listed = {(p["name"], p["kind"]): p for p in json.loads(ehcli("plugins", "--json").stdout)}
    for key in PLUGINS:
        assert key in listed, f"{key} is not listed: is the distribution installed?"
        assert listed[key]["distribution"] == "ehcli-plugin-template"
        assert listed[key]["status"] == "ok", listed[key]["error"]
        assert listed[key]["api_version"].split(".")[0] == API_VERSION.split(".")[0]


def test_controller_conforms() -> None:
    check_controller(PressureFeedback)


@pytest.mark.parametrize("model", [DahlFriction])
def test_friction_models_conform(model: type[FrictionModel]) -> None:
    check_friction_model(model)


def test_ehcli_plugins_check_and_show() -> None:
    for name, _ in PLUGINS:
        assert ehcli("plugins", "check", name).stdout.startswith("pass ")
    shown = json.loads(ehcli("plugins", "show", "template-dahl", "--json").stdout)
    assert shown["n_states"] == 1 and shown["states"][0]["unit"] == "m"
    assert {p["name"]: p["unit"] for p in shown["parameters"]}["sigma"] == "N/m"


def test_dahl_slides_at_its_coulomb_force() -> None:
    p = DahlFriction.Params()
    # a plugin gets its keys stacked over the batch (here one case), as the runner does
    estimate = DahlFriction(stack_params([p]), 1).estimate(np.array([0.1]))
    assert estimate == pytest.approx([p.Fc + p.viscous * 0.1])


@pytest.mark.parametrize("friction", ["template-dahl"])
def test_runs_in_an_experiment(tmp_path: Path, friction: str) -> None:
    experiment = tmp_path / "e.toml"
    experiment.write_text(f"""
[experiment]
name = "template"
duration = 0.5
[friction]
model = "{friction}"
[reference]
kind = "sine"
offset = 500.0
amplitude = 300.0
frequency = 2.0
[controller]
model = "template-pressure"
""")
    out = ehcli("run", experiment, "--out", tmp_path / "r", check=False)
    assert out.returncode == 0, out.stderr
    assert " ok " in out.stdout
    (stored,) = (tmp_path / "r" / "timeseries").glob("case-*.parquet")
    series = pd.read_parquet(stored)
    assert "ctrl.e3" in series.columns
    if friction == "template-dahl":
        # the internal state is recorded; it moves, within its steady deflection Fc / sigma
        p = DahlFriction.Params()
        assert 0.0 < abs(series["friction.z"]).max() <= p.Fc / p.sigma * (1 + 1e-9)
