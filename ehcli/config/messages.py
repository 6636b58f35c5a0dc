"""One line for a pydantic ValidationError: ``[table] key: what is wrong``.

An unknown table or key says which one was probably meant (difflib's
closest, :func:`~ehcli.errors.did_you_mean`) before it lists the allowed ones.
"""

from __future__ import annotations

import datetime
from typing import Any

from pydantic import BaseModel, ValidationError

from ehcli.config.limits import clip
from ehcli.errors import did_you_mean

__all__ = ["describe", "toml_type"]

#: What a wrong-type error expects, by pydantic's error type.
_EXPECTED = {
    "float_type": "a valid number (a TOML float or integer)",
    "int_type": "an integer",
    "int_from_float": "an integer (no decimal point)",
    "bool_type": "true or false",
    "string_type": "a string (in quotes)",
    "list_type": "an array",
    "dict_type": "a table",
    "model_type": "a table",
    "model_attributes_type": "a table",
}


#: A bound's pydantic error type -> its context key and words.
_BOUNDS = {
    "greater_than": ("gt", "greater than"),
    "greater_than_equal": ("ge", "greater than or equal to"),
    "less_than": ("lt", "less than"),
    "less_than_equal": ("le", "less than or equal to"),
}


def toml_type(value: Any) -> str:
    """The TOML type of a parsed value, for messages."""
    if isinstance(value, bool):
        return "boolean"
    for kind, name in (
        (int, "integer"),
        (float, "float"),
        (str, "string"),
        (list, "array"),
        (dict, "table"),
        (datetime.datetime, "date-time"),
        (datetime.date, "date"),
        (datetime.time, "time"),
    ):
        if isinstance(value, kind):
            return name
    return type(value).__name__


def _echo(value: Any) -> str:
    """A value as TOML would write it, cut short."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return clip(repr(value))


def _allowed_keys(model: type[BaseModel], loc: tuple[int | str, ...]) -> list[str]:
    for part in loc:
        info = model.model_fields.get(part) if isinstance(part, str) else None
        annotation = getattr(info, "annotation", None)
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            model = annotation
        else:
            break
    return list(model.model_fields)


def describe(error: ValidationError, model: type[BaseModel], prefix: tuple[str, ...] = ()) -> str:
    """One line for the first error: ``[table] key: what is wrong``."""
    # an unknown or missing key says more than a bad value: report it first
    errors = sorted(error.errors(), key=lambda e: e["type"] not in ("extra_forbidden", "missing"))
    first = errors[0]
    # union members add tags such as "list[float]" to the location: drop them
    loc = prefix + tuple(p for p in first["loc"] if not (isinstance(p, str) and "[" in p))
    kind = first["type"]
    if len(loc) == 1:
        if kind == "extra_forbidden":
            hint = did_you_mean(str(loc[0]), model.model_fields)
            return f"unknown table [{loc[0]}]{hint}; allowed: {', '.join(model.model_fields)}"
        if kind == "missing":
            return f"missing table [{loc[0]}]"
    key = ".".join(str(p) for p in loc[1:])
    if not loc:  # a check across tables: its message names them
        return clip(first["msg"].removeprefix("Value error, "), 300)
    where = f"[{loc[0]}] {key}" if key else f"[{loc[0]}]"
    if kind == "extra_forbidden":
        keys = _allowed_keys(model, loc[:-1])
        hint = did_you_mean(str(loc[-1]), keys)
        return f"{where}: unknown key{hint}; allowed: {', '.join(keys) or 'none'}"
    if kind == "missing":
        return f"{where}: missing required key"
    if kind in _EXPECTED:
        value = first["input"]
        return f"{where}: expected {_EXPECTED[kind]}, got a TOML {toml_type(value)}: {_echo(value)}"
    if kind in _BOUNDS and isinstance(first.get("ctx", {}).get(_BOUNDS[kind][0]), int | float):
        name, words = _BOUNDS[kind]
        return f"{where}: must be {words} {first['ctx'][name]:g} (got {_echo(first['input'])})"
    message = first["msg"].removeprefix("Value error, ")
    return f"{where}: {clip(message, 200)} (got {_echo(first['input'])})"
