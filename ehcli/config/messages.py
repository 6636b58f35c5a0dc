"""One line for a pydantic ValidationError: ``[table] key: what is wrong``."""

from __future__ import annotations

from pydantic import BaseModel, ValidationError

__all__ = ["describe"]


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
            return f"unknown table [{loc[0]}]; allowed: {', '.join(model.model_fields)}"
        if kind == "missing":
            return f"missing table [{loc[0]}]"
    key = ".".join(str(p) for p in loc[1:])
    if not loc:  # a check across tables: its message names them
        return first["msg"].removeprefix("Value error, ")
    where = f"[{loc[0]}] {key}" if key else f"[{loc[0]}]"
    if kind == "extra_forbidden":
        allowed = ", ".join(_allowed_keys(model, loc[:-1])) or "none"
        return f"{where}: unknown key; allowed: {allowed}"
    if kind == "missing":
        return f"{where}: missing required key"
    message = first["msg"].removeprefix("Value error, ")
    return f"{where}: {message} (got {first['input']!r})"
