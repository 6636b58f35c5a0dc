"""`ehcli schema`: the experiment file's JSON Schema, from the pydantic models.

The ``[controller]`` and ``[friction]`` tables get one alternative per
installed plugin (its ``model`` name and its own ``Params``), so an editor
completes and checks a plugin's keys too.
"""

from __future__ import annotations

import copy
from typing import Any

from ehcli.config import ExperimentFile
from ehcli.plugin.registry import discover

__all__ = ["experiment_schema"]


def _plugin_alternatives(kind: str, defs: dict[str, Any]) -> list[dict[str, Any]]:
    alternatives = []
    for info in discover():
        if info.kind != kind or info.cls is None:
            continue
        schema = info.cls.Params.model_json_schema(ref_template="#/$defs/{model}")
        defs.update(schema.pop("$defs", {}))
        properties = {
            "model": {"const": info.name, "description": f"{info.distribution} {info.version}"},
            **schema.get("properties", {}),
        }
        alternatives.append(
            {"type": "object", "title": info.name, "properties": properties, "required": ["model"]}
        )
    return alternatives


def experiment_schema() -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of an experiment file, with the installed plugins."""
    schema = copy.deepcopy(ExperimentFile.model_json_schema(ref_template="#/$defs/{model}"))
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "ehcli experiment file"
    defs = schema.setdefault("$defs", {})
    for table, kind in (("controller", "controller"), ("friction", "friction")):
        alternatives = _plugin_alternatives(kind, defs)
        if alternatives:
            schema["properties"][table] = {
                "anyOf": alternatives,
                "description": f"[{table}]: model and its keys",
            }
    return schema
