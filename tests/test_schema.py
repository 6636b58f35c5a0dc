"""`ehcli schema`: every shipped experiment validates against it; a bad key does not."""

import copy
import json
import tomllib

import jsonschema
import pytest

from tests.conftest import REPO

#: Experiment files; the tuning files in tune/ folders hold [tune] only.
FILES = sorted(p for p in (REPO / "experiments").rglob("*.toml") if p.parent.name != "tune")
TUNE_FILES = sorted((REPO / "experiments").rglob("tune/*.toml"))


@pytest.fixture(scope="module")
def schema(tmp_path_factory):
    from click.testing import CliRunner

    from ehcli.cli import main

    result = CliRunner().invoke(main, ["schema"])
    assert result.exit_code == 0
    return json.loads(result.output)


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_shipped_experiments_validate(schema, path):
    jsonschema.validate(tomllib.loads(path.read_text()), schema)


@pytest.mark.parametrize("path", TUNE_FILES, ids=lambda p: p.name)
def test_shipped_tuning_files_load(path):
    """Each tuning file names an experiment and float keys that validate at both bounds."""
    from ehcli.tune.problem import load_problem

    problem = load_problem(path)
    assert problem.experiment_path.is_file() and problem.spec.keys


def test_schema_refuses_what_the_loader_refuses(schema):
    doc = tomllib.loads((REPO / "experiments/paper/fig14-c2.toml").read_text())
    doc["plant"]["mass"] = 24.0
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(doc, schema)
    doc = tomllib.loads((REPO / "experiments/paper/fig14-c2.toml").read_text())
    doc["controller"]["model"] = "nonesuch"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(doc, schema)
    assert {"alleyne-c2", "pi"} <= {a["title"] for a in schema["properties"]["controller"]["anyOf"]}


def test_schema_closes_plugin_tables_and_checks_subtables(schema):
    """An unknown plugin key or a wrong subtable key is refused, as by the loader;
    the dist:name spelling and another model's subtable are accepted."""
    base = tomllib.loads((REPO / "experiments/paper/fig14-c2.toml").read_text())
    doc = copy.deepcopy(base)
    doc["controller"]["K33"] = 1.0
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(doc, schema)
    doc = copy.deepcopy(base)
    doc["friction"]["lugre"] = {"sigma0": 1.0e6}
    jsonschema.validate(doc, schema)
    doc["friction"]["lugre"] = {"sigma9": 1.0e6}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(doc, schema)
    doc = copy.deepcopy(base)
    doc["controller"]["model"] = "ehcli-builtin:" + doc["controller"]["model"]
    jsonschema.validate(doc, schema)
