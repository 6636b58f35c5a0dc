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
    """One closed object schema per working plugin of ``kind``.

    Each alternative allows ``model`` (the plugin's name, and its
    ``dist:name`` spelling; only the latter for a name two distributions
    offer), the plugin's own keys, and a subtable per installed model of the
    kind (``[friction.lugre]``), checked against that model's keys; anything
    else is refused, as the loader refuses it.
    """
    infos = [info for info in discover(full=False) if info.kind == kind and info.cls]
    subtables: dict[str, dict[str, Any]] = {}
    own: dict[str, dict[str, Any]] = {}
    for info in infos:
        assert info.cls is not None
        schema = info.cls.Params.model_json_schema(ref_template="#/$defs/{model}")
        defs.update(schema.pop("$defs", {}))
        name = f"{kind}.{info.qualified_name}"
        defs[name] = {**schema, "additionalProperties": False}
        own[info.qualified_name] = schema.get("properties", {})
        subtables.setdefault(info.name, {"$ref": f"#/$defs/{name}"})
    alternatives = []
    for info in infos:
        names = [info.qualified_name]
        if info.status != "conflict":
            names.insert(0, info.name)
        keys = own[info.qualified_name]
        properties = {
            "model": {"enum": names, "description": f"{info.distribution} {info.version}"},
            **{model: ref for model, ref in subtables.items() if model not in keys},
            **keys,
        }
        alternatives.append(
            {
                "type": "object",
                "title": info.name,
                "properties": properties,
                "required": ["model"],
                "additionalProperties": False,
            }
        )
    return alternatives


def experiment_schema() -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of an experiment file, with the installed plugins."""
    schema = copy.deepcopy(ExperimentFile.model_json_schema(ref_template="#/$defs/{model}"))
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "ehcli experiment file"
    defs = schema.setdefault("$defs", {})
    # a driven run's command is its recording's: [controller] is required of the others only
    schema["required"] = [name for name in schema.get("required", []) if name != "controller"]
    schema["if"] = {
        "properties": {
            "experiment": {"properties": {"source": {"const": "driven"}}, "required": ["source"]}
        },
        "required": ["experiment"],
    }
    schema["else"] = {"required": ["controller"]}
    for table, kind in (("controller", "controller"), ("friction", "friction")):
        alternatives = _plugin_alternatives(kind, defs)
        if alternatives:
            schema["properties"][table] = {
                "anyOf": alternatives,
                "description": f"[{table}]: model and its keys",
            }
    return schema
