"""`ehcli schema`: every shipped experiment validates against it; a bad key does not."""

import json
import tomllib

import jsonschema
import pytest

from tests.conftest import REPO

FILES = sorted((REPO / "experiments").rglob("*.toml"))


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
