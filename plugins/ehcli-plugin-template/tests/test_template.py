"""The template's plugins: installed and listed by ehcli, and conforming to the contracts."""

import json
import subprocess
import sys

from ehcli.api import check_controller, check_friction_model
from ehcli.plugin.registry import load_plugin


def test_installed_and_listed_by_ehcli_plugins():
    out = subprocess.run([sys.executable, "-m", "ehcli", "plugins", "--json"],
                         capture_output=True, text=True, check=True)
    listed = {(p["name"], p["kind"]): p for p in json.loads(out.stdout)}
    for key in (("template-pressure", "controller"), ("template-tanh", "friction")):
        assert key in listed, f"{key} is not listed: is the distribution installed?"
        assert listed[key]["distribution"] == "ehcli-plugin-template"
        assert listed[key]["status"] == "ok"


def test_controller_conforms():
    check_controller(load_plugin("controller", "template-pressure", "test"))


def test_friction_model_conforms():
    check_friction_model(load_plugin("friction", "template-tanh", "test"))


def test_runs_in_an_experiment(tmp_path):
    experiment = tmp_path / "e.toml"
    experiment.write_text("""
[experiment]
name = "template"
duration = 0.5
[friction]
model = "template-tanh"
[reference]
kind = "constant"
offset = 500.0
[controller]
model = "template-pressure"
""")
    out = subprocess.run([sys.executable, "-m", "ehcli", "run", str(experiment), "--out",
                          str(tmp_path / "r")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert " ok " in out.stdout
