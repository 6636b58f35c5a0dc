"""The unit of every key of an experiment file, from the declarations of its tables.

A core table's field says its unit in its description, by the conventions
of the built-in plugins (``"what, unit"``, ``"unit, remark"``, the unit
alone), or in ``json_schema_extra={"unit": ...}``; a plugin's ``Params``
fields say theirs the same way (:func:`field_unit`, what ``ehcli plugins
show`` prints). The plant's parameters have their units in
:data:`~ehcli.plugin.plant_params.PLANT_UNITS`. :func:`key_unit` reads the
unit of a dotted key (``plant.c_neg``, ``controller.K3``,
``friction.lugre.sigma0``) from them: what the store's ``units.parquet`` and
``ehcli compare`` give for every parameter column.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

from ehcli.plugin.plant_params import PLANT_UNITS

if TYPE_CHECKING:
    from pydantic import BaseModel
    from pydantic.fields import FieldInfo

__all__ = ["experiment_plugins", "field_unit", "key_unit", "parameter_units"]

_UNIT_SYMBOL = re.compile(
    r"^(?:1|(?:m|s|N|Pa|V|Hz|kg|rad|W|J|bar|mm|um|ms|deg|A)"
    r"(?:\^-?[0-9]+(?:\.[0-9]+)?)?)$"  # not \d: it takes any script's digits
)


def _unit_like(text: str) -> bool:
    """Whether ``text`` reads as a unit: ``N s/m``, ``Pa^0.5/(m s)``, ``1/s``, ``-``."""
    text = text.strip()
    if text == "-":
        return True
    tokens = text.split()
    if not tokens or tokens[0] == "per" or tokens[-1] == "per":
        return False
    for token in tokens:
        if token == "per":
            continue
        factors = re.split(r"[/*]", token.replace("(", "").replace(")", ""))
        if not all(_UNIT_SYMBOL.match(f) for f in factors):
            return False
    return True


def field_unit(field: FieldInfo) -> tuple[str, str]:
    """A Params field's ``(unit, description)``.

    The unit is ``json_schema_extra["unit"]`` when given, else read from the
    description by the built-ins' conventions: ``"what, unit"``,
    ``"what, unit; remark"``, ``"unit, remark"``, ``"unit: remark"`` or the
    unit alone (``"Hz"``); ``"-"`` is a pure number.
    """
    text = (field.description or "").strip()
    extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
    if "unit" in extra:
        return str(extra["unit"]), text
    main, semicolon, remark = text.partition(";")
    main, remark = main.strip(), remark.strip()

    def joined(*parts: str) -> str:
        return "; ".join(p for p in parts if p)

    if ", " in main:
        head, tail = main.rsplit(", ", 1)
        if _unit_like(tail):
            return tail, joined(head, remark)
        first, rest = main.split(", ", 1)
        if _unit_like(first):
            return first, joined(rest, remark)
    prefix, colon, rest = main.partition(": ")
    if colon and _unit_like(prefix):
        return prefix, joined(rest, remark)
    if main and _unit_like(main):
        return main, remark
    return "", text


def _model_field_unit(model: type[BaseModel], name: str) -> str | None:
    """The unit ``model``'s field ``name`` declares (``""``: a pure number); None: no field."""
    field = model.model_fields.get(name)
    if field is None:
        return None
    unit = field_unit(field)[0]
    return "" if unit == "-" else unit


def _table_model(table: str) -> type[BaseModel] | None:
    """The pydantic model of a core table of the experiment file, by its name."""
    from pydantic import BaseModel

    from ehcli.config.tables import ExperimentFile

    field = ExperimentFile.model_fields.get(table)
    annotation = getattr(field, "annotation", None)
    for candidate in (annotation, *getattr(annotation, "__args__", ())):
        if isinstance(candidate, type) and issubclass(candidate, BaseModel):
            return candidate
    return None


#: Units the tables cannot declare in a field of their own.
_FIXED = {
    "reference.offset": "N",  # the reference is a force (an open-loop command's are V)
    "reference.amplitude": "N",
    "sweep.replicate": "",
}


def key_unit(key: str, plugins: Mapping[str, Mapping[str, type]] | None = None) -> str:
    """The unit of a dotted key of an experiment file (``""`` when it has none).

    Parameters
    ----------
    key : str
        ``plant.c_neg``, ``controller.K3``, ``controller.alleyne-c2.K3``,
        ``sensors.position_noise``, ``reference.frequency``, ...
    plugins : mapping, optional
        ``{"controller": {model: cls, ...}, "friction": {...}}``: the plugin
        classes whose ``Params`` may declare a ``controller.*`` or
        ``friction.*`` key. ``kind.<model>.key`` asks that model first; a
        plain ``kind.key`` the models in their order (a run's chosen one
        first), the first declaring it winning.

    Returns
    -------
    str
        An SI unit such as ``"m/Pa"``, or ``""`` for a pure number, a name,
        or a key nothing declares.
    """
    if key in _FIXED:
        return _FIXED[key]
    table, _, rest = key.partition(".")
    if table == "plant":
        return PLANT_UNITS.get(rest, "")
    if table in ("controller", "friction"):
        classes = dict((plugins or {}).get(table, {}))
        model, _, name = rest.rpartition(".")
        ordered = [classes.pop(model)] if model in classes else []
        for cls in [*ordered, *classes.values()]:
            unit = _model_field_unit(cls.Params, name)  # type: ignore[attr-defined]
            if unit is not None:
                return unit
        return ""
    model_table = _table_model(table)
    if model_table is None or "." in rest:
        return ""
    return _model_field_unit(model_table, rest) or ""


def parameter_units(
    keys: Iterable[str], plugins: Mapping[str, Mapping[str, type]] | None = None
) -> dict[str, str]:
    """:func:`key_unit` of each of ``keys``: ``{key: unit}``, in their order."""
    return {key: key_unit(key, plugins) for key in keys}


def experiment_plugins(raw: Mapping[str, Any], where: str = "units") -> dict[str, dict[str, type]]:
    """The plugin classes an experiment (as parsed) runs: its models and the swept ones.

    ``{"controller": {model: cls}, "friction": {model: cls}}``, the table's
    own model first, then those ``[sweep]`` grid or zip lists give
    ``kind.model``; a model that is not installed is left out.
    """
    from ehcli.plugin.registry import load_plugin, split_name

    def table(value: Any) -> dict[str, Any]:
        return value if isinstance(value, dict) else {}

    sweep, plugins = table(raw.get("sweep")), table(raw.get("plugins"))
    prefer = plugins.get("prefer", [])
    found: dict[str, dict[str, type]] = {}
    for kind, default in (("controller", None), ("friction", "none")):
        names = [table(raw.get(kind)).get("model", default)]
        for axis in ("grid", "zip"):
            listed = table(sweep.get(axis)).get(f"{kind}.model", [])
            names += listed if isinstance(listed, list) else []
        found[kind] = {}
        for name in dict.fromkeys(n for n in names if isinstance(n, str)):
            try:
                # the declarations alone: a reader of stored runs needs no smoke step (nor numba)
                found[kind][split_name(name)[1]] = load_plugin(
                    kind, name, where, prefer, smoke=False
                )
            except Exception:  # noqa: BLE001 -- not installed (an old run): no units from it
                continue
    return found
