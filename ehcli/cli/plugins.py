"""``ehcli plugins``: what is installed, what is broken, and what one plugin offers.

ehcli plugins                 # the table (or --json)
ehcli plugins show NAME       # parameters, signals, needs of one plugin
ehcli plugins check NAME      # the conformance suite on it
"""

from __future__ import annotations

import inspect
import json
import tomllib
import typing
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import click

from ehcli.config.units import field_unit
from ehcli.errors import UserError, did_you_mean

if TYPE_CHECKING:  # the CLI imports the registry (numpy, numba) only when it runs
    from pydantic.fields import FieldInfo

    from ehcli.plugin.contracts import Signal
    from ehcli.plugin.registry import PluginInfo

__all__ = ["field_unit", "plugins"]


def _listing(info: PluginInfo) -> dict[str, Any]:
    return {
        "name": info.name,
        "kind": info.kind,
        "distribution": info.distribution,
        "version": info.version,
        "status": info.status,
        "error": info.error,
        "conflicts": list(info.conflicts),
        "note": info.note,
        "api_version": info.api_version,
        "entry_point": info.target,
    }


def _status_text(info: PluginInfo) -> str:
    if info.status == "broken":
        return f"broken: {info.error}"
    if info.status == "conflict":
        return (
            f"conflict: {info.kind} {info.name!r} is also in {', '.join(info.conflicts)}; "
            f'choose with "{info.qualified_name}"'
        )
    return "ok" if info.note is None else f"ok ({info.note})"


@click.group(invoke_without_command=True)
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
@click.pass_context
def plugins(ctx: click.Context, as_json: bool) -> None:
    """List installed controllers and friction models, and broken or conflicting plugins.

    Each plugin is checked as it loads (contract, api_version, one smoke step
    on two cases); a broken one is listed with its reason. A name offered by
    two distributions is listed as a conflict: choose one as DIST:NAME.

    \b
    Examples:
      ehcli plugins
      ehcli plugins --json
      ehcli plugins show alleyne-c2
      ehcli plugins check karnopp-stribeck
    """
    if ctx.invoked_subcommand is not None:
        return
    from ehcli.plugin.registry import discover

    infos = discover()
    if as_json:
        click.echo(json.dumps([_listing(i) for i in infos], indent=2))
        return
    header = ("name", "kind", "distribution", "version", "status")
    rows = [(i.name, i.kind, i.distribution, i.version, _status_text(i)) for i in infos]
    click.echo(_plain_table(rows, header))


def _find(name: str, kind: str | None, single: bool) -> list[PluginInfo]:
    """The registered plugins ``name`` (or ``dist:name``) means, or a UserError."""
    from ehcli.plugin.registry import discover, normalize_distribution, split_name

    distribution, bare = split_name(name)
    wanted = None if distribution is None else normalize_distribution(distribution)
    found = [
        i
        for i in discover()
        if i.name == bare
        and (kind is None or i.kind == kind)
        and (wanted is None or normalize_distribution(i.distribution) == wanted)
    ]
    if not found:
        installed = sorted({i.name for i in discover() if kind is None or i.kind == kind})
        raise UserError(
            f"no plugin {name!r}{f' of kind {kind}' if kind else ''}"
            f"{did_you_mean(name, installed)}; installed: {', '.join(installed)} "
            "(see `ehcli plugins`)"
        )
    kinds = sorted({i.kind for i in found})
    if len(kinds) > 1:
        raise UserError(f"{name!r} is both a {' and a '.join(kinds)}: give --kind")
    if single and len(found) > 1:
        dists = ", ".join(i.distribution for i in found)
        raise UserError(
            f"{found[0].kind} {bare!r} is offered by several distributions "
            f"({dists}); name one, e.g. `ehcli plugins check "
            f"{found[-1].qualified_name}`"
        )
    return found


def _type_name(annotation: Any) -> str:
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        return " | ".join(repr(a) for a in typing.get_args(annotation))
    if origin is not None:
        args = ", ".join(_type_name(a) for a in typing.get_args(annotation))
        name = getattr(origin, "__name__", str(origin))
        return f"{name}[{args}]" if name != "UnionType" else args.replace(", ", " | ")
    if annotation is type(None):
        return "None"
    return getattr(annotation, "__name__", str(annotation).replace("typing.", ""))


_BOUNDS = (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))


def _range(field: FieldInfo) -> str:
    parts = []
    for constraint in field.metadata:
        for attribute, symbol in _BOUNDS:
            value = getattr(constraint, attribute, None)
            if value is not None:
                parts.append(
                    f"{symbol} {value:g}" if isinstance(value, float) else f"{symbol} {value}"
                )
    return ", ".join(parts)


def _default(field: FieldInfo) -> Any:
    from pydantic_core import PydanticUndefined

    if field.default_factory is not None:
        return "(computed)"
    return "required" if field.default is PydanticUndefined else field.default


def _parameters(cls: Any) -> list[dict[str, Any]]:
    rows = []
    for name, field in cls.Params.model_fields.items():
        unit, description = field_unit(field)
        default = _default(field)
        rows.append(
            {
                "name": name,
                "type": _type_name(field.annotation),
                "default": default
                if isinstance(default, int | float | str | bool | type(None) | list)
                else repr(default),
                "unit": unit,
                "range": _range(field),
                "description": description,
            }
        )
    return rows


def _declared(declared: dict[str, Signal]) -> list[dict[str, str]]:
    return [
        {"name": name, "unit": s.unit, "group": s.group, "label": s.label}
        for name, s in declared.items()
    ]


def _summary(cls: type) -> str:
    doc = inspect.getdoc(cls) or ""
    return doc.split("\n\n")[0].replace("\n", " ").replace("``", "").strip()


def _details(info: PluginInfo) -> dict[str, Any]:
    out = _listing(info)
    cls: Any = info.cls
    if cls is None:
        return out
    out["summary"] = _summary(cls)
    out["parameters"] = _parameters(cls)
    if info.kind == "controller":
        out["signals"] = _declared(cls.SIGNALS)
        try:
            out["needs"] = sorted(cls.needs(cls.Params()))
        except Exception as exc:  # required keys, or needs() itself raising
            out["needs"] = None
            out["needs_error"] = f"{type(exc).__name__}: {str(exc).splitlines()[0]}"
    else:
        out["n_states"] = cls.n_states
        out["states"] = _declared(cls.STATES)
    return out


def _plain_table(rows: Sequence[Sequence[Any]], header: Sequence[str]) -> str:
    """Text columns, each as wide as its widest cell (none left as numbers: versions stay)."""
    from tabulate import tabulate

    return tabulate(rows, headers=header, tablefmt="plain", disable_numparse=True)


def _table(rows: list[dict[str, Any]], columns: list[str]) -> list[str]:
    cells = [["" if r.get(c) is None else str(r[c]) for c in columns] for r in rows]
    return ["  " + line for line in _plain_table(cells, columns).splitlines()]


def _show_text(d: dict[str, Any]) -> list[str]:
    table = "controller" if d["kind"] == "controller" else "friction"
    lines = [
        f"{d['name']}  ({d['kind']})",
        f"  distribution  {d['distribution']} {d['version']}",
        f"  entry point   {d['entry_point']}",
        f"  api_version   {d['api_version'] or '?'}",
        f"  status        {d['status']}"
        + (f": {d['error']}" if d["error"] else "")
        + (f" (also in {', '.join(d['conflicts'])})" if d["conflicts"] else ""),
    ]
    if d.get("note"):
        lines.append(f"  note          {d['note']}")
    if "summary" not in d:
        return lines
    if d["summary"]:
        lines += ["", f"  {d['summary']}"]
    lines += ["", f"parameters ([{table}] keys besides model)"]
    if d["parameters"]:
        lines += _table(
            d["parameters"], ["name", "type", "default", "unit", "range", "description"]
        )
    else:
        lines.append("  (none)")
    if d["kind"] == "controller":
        lines += ["", "signals (recorded as ctrl.<name>)"]
        lines += (
            _table(d["signals"], ["name", "unit", "group", "label"])
            if d["signals"]
            else ["  (none declared)"]
        )
        from ehcli.plugin.contracts import NEEDS

        lines += ["", "needs (with the default parameters)"]
        if d["needs"] is None:
            lines.append(f"  (not known: {d['needs_error']})")
        elif d["needs"]:
            lines += [f"  {need}: {NEEDS.get(need, '?')}" for need in d["needs"]]
        else:
            lines.append("  nothing beyond the measured x, p_load and x_spool")
    else:
        lines += ["", f"states (n_states = {d['n_states']}, recorded as friction.<name>)"]
        lines += (
            _table(d["states"], ["name", "unit", "group", "label"])
            if d["states"]
            else ["  (none declared)"]
        )
    return lines


_KIND = click.Choice(["controller", "friction"])


@plugins.command()
@click.argument("name")
@click.option("--kind", type=_KIND, help="Controller or friction, when NAME is both.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")
def show(name: str, kind: str | None, as_json: bool) -> None:
    """What plugin NAME (or DIST:NAME) is: its parameters, signals or states, and needs.

    Parameters come from the plugin's Params model: type, default, unit (the
    description's trailing ", unit", or json_schema_extra={"unit": ...}),
    range and description.

    \b
    Examples:
      ehcli plugins show alleyne-c2
      ehcli plugins show ehcli-builtin:lugre --json
    """
    details = [_details(info) for info in _find(name, kind, single=False)]
    if as_json:
        click.echo(json.dumps(details if len(details) > 1 else details[0], indent=2, default=repr))
        return
    click.echo("\n\n".join("\n".join(_show_text(d)) for d in details))


def _param_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


@plugins.command()
@click.argument("name")
@click.option("--kind", type=_KIND, help="Controller or friction, when NAME is both.")
@click.option(
    "--param",
    "params",
    multiple=True,
    metavar="KEY=VALUE",
    help="A parameter for the check (repeatable; TOML value, else string); "
    "default: the Params defaults.",
)
def check(name: str, kind: str | None, params: tuple[str, ...]) -> None:
    """Run the conformance suite on plugin NAME (or DIST:NAME): exit 0 pass, 1 fail.

    The suite is ehcli.api's check_controller or check_friction_model, the one
    a plugin's own tests run; a controller with a compiled step also gets
    check_compiled_step (its kernel against its numpy step, exactly).

    \b
    Examples:
      ehcli plugins check alleyne-c2 --param velocity='"kalman"'
      ehcli plugins check template-dahl
    """
    from ehcli.plugin.contracts import Controller, FrictionModel
    from ehcli.testing.conformance import (
        check_compiled_step,
        check_controller,
        check_friction_model,
    )

    (info,) = _find(name, kind, single=True)
    values = {}
    for item in params:
        key, equals, value = item.partition("=")
        if not equals or not key.strip():
            raise UserError(f"--param {item!r}: expected KEY=VALUE")
        values[key.strip()] = _param_value(value.strip())
    label = f"{info.kind} {info.name!r} ({info.distribution} {info.version})"
    if info.cls is None:
        click.echo(f"FAIL {label}: broken: {info.error}")
        click.get_current_context().exit(1)
    cls = info.cls
    suite = check_controller if info.kind == "controller" else check_friction_model
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            # the registry loads a class only when it subclasses its kind's base
            if suite is check_controller and issubclass(cls, Controller):
                check_controller(cls, values or None)
                if "compiled" in vars(cls):  # its own compiled step: the same numbers
                    check_compiled_step(cls, values or None)
            elif suite is check_friction_model and issubclass(cls, FrictionModel):
                check_friction_model(cls, values or None)
            else:
                raise TypeError(f"{cls.__qualname__} is not a {info.kind} plugin class")
    except AssertionError as exc:
        failure = f"FAIL {label}: {str(exc).strip()}"
    except Exception as exc:  # the plugin raised inside the suite
        first = str(exc).strip().splitlines()
        failure = f"FAIL {label}: raised {type(exc).__name__}" + (f": {first[0]}" if first else "")
    else:
        for warning in caught:
            click.echo(f"warning: {warning.message}")
        checked = suite.__name__
        if suite is check_controller and "compiled" in vars(cls):
            checked += ", check_compiled_step"
        click.echo(f"pass {label}: {checked}")
        return
    click.echo(failure)
    click.get_current_context().exit(1)
