"""The template's plugins: conforming, listed and checked by ehcli, and running.

Like the plugins, the tests import ``ehcli.api`` only; the conformance suite
takes the classes themselves, and the ``plugins`` fixture (conftest.py)
registers them by name for what runs ``ehcli``, so nothing here needs the
distribution installed but the last test, which checks the installed entry
points when it is (``make test-template`` installs it first).
"""

import json
import os
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from ehcli_plugin_template.controller import PressureFeedback
from ehcli_plugin_template.dahl import DahlFriction

from ehcli.api import (
    API_VERSION,
    check_compiled_step,
    check_controller,
    check_friction_model,
    load_plugin,
    stack_params,
)

ROOT = Path(__file__).resolve().parents[1]
DISTRIBUTION = "ehcli-plugin-template"


def ehcli(*args: object, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """``ehcli ARGS`` as a process (it sees the registered plugins: EHCLI_PLUGINS)."""
    return subprocess.run(
        [sys.executable, "-m", "ehcli", *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
    )


def test_controller_conforms() -> None:
    check_controller(PressureFeedback)
    # feedforward and estimator-free settings: the checks `ehcli plugins check` offers
    check_controller(
        PressureFeedback, friction=load_plugin("friction", "karnopp-stribeck"), estimator="none"
    )


def test_the_compiled_step_gives_the_numbers_of_step() -> None:
    assert check_compiled_step(PressureFeedback, {"Kp": 3.0e-11})
    assert check_compiled_step(PressureFeedback, estimator="none")


def test_friction_model_conforms() -> None:
    # also its estimate_kernel against estimate(), and its kernel in the plant's loop
    check_friction_model(DahlFriction)


def test_dahl_slides_at_its_coulomb_force() -> None:
    p = DahlFriction.Params()
    # a plugin gets its keys stacked over the batch (here one case), as the runner does
    estimate = DahlFriction(stack_params([p]), 1).estimate(np.array([0.1]))
    assert estimate == pytest.approx([p.Fc + p.viscous * 0.1])


def test_listed_checked_and_shown_by_ehcli(plugins: dict[str, type]) -> None:
    listed = {p["name"]: p for p in json.loads(ehcli("plugins", "--json").stdout)}
    for name in plugins:
        assert listed[name]["status"] == "ok", listed[name]["error"]
        assert listed[name]["api_version"] == "2.1"
        checked = ehcli("plugins", "check", name)
        assert checked.returncode == 0 and checked.stdout.startswith("pass "), checked.stdout
        if name == "template-pressure":
            assert "check_compiled_step" in checked.stdout
    shown = json.loads(ehcli("plugins", "show", "template-dahl", "--json").stdout)
    assert shown["n_states"] == 1 and shown["states"][0]["unit"] == "m"
    assert {p["name"]: p["unit"] for p in shown["parameters"]}["sigma"] == "N/m"


def test_runs_in_an_experiment(plugins: dict[str, type], tmp_path: Path) -> None:
    experiment = tmp_path / "e.toml"
    experiment.write_text("""
[experiment]
name = "template"
duration = 0.5
[friction]
model = "template-dahl"
[reference]
kind = "sine"
offset = 500.0
amplitude = 300.0
frequency = 2.0
[controller]
model = "template-pressure"
""")
    out = ehcli("run", experiment, "--out", tmp_path / "r")
    assert out.returncode == 0, out.stderr
    assert " ok " in out.stdout
    (stored,) = (tmp_path / "r" / "timeseries").glob("case-*.parquet")
    series = pd.read_parquet(stored)
    assert "ctrl.e3" in series.columns
    # the internal state is recorded; it moves, within its steady deflection Fc / sigma
    p = DahlFriction.Params()
    assert 0.0 < abs(series["friction.z"]).max() <= p.Fc / p.sigma * (1 + 1e-9)


def _entry_points(groups: dict[str, dict[str, str]]) -> dict[str, str]:
    return {name: target for group in groups.values() for name, target in group.items()}


def test_the_entry_points_name_the_plugins(plugins: dict[str, type]) -> None:
    """pyproject.toml registers each plugin under the name the tests give it."""
    project: dict[str, Any] = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert _entry_points(project["entry-points"]) == {
        name: f"{cls.__module__}:{cls.__qualname__}" for name, cls in plugins.items()
    }
    assert project["name"] == DISTRIBUTION


def test_installed_as_a_user_gets_it(plugins: dict[str, type]) -> None:
    """Installed, ehcli finds the plugins by the distribution's own entry points."""
    try:
        installed = metadata.distribution(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        pytest.skip(f"{DISTRIBUTION} is not installed (pip install -e . to check its entry points)")
    groups = {"ehcli.controllers", "ehcli.friction"}
    assert {ep.name for ep in installed.entry_points if ep.group in groups} == set(plugins)
    unregistered = {k: v for k, v in os.environ.items() if k != "EHCLI_PLUGINS"}
    listed = json.loads(ehcli("plugins", "--json", env=unregistered).stdout)
    by_name = {p["name"]: p for p in listed if p["distribution"] == DISTRIBUTION}
    assert set(by_name) == set(plugins), "is the distribution installed?"
    for info in by_name.values():
        assert info["status"] == "ok", info["error"]
        assert info["api_version"].split(".")[0] == API_VERSION.split(".")[0]
