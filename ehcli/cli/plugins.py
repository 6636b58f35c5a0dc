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
    from ehcli.plugin.registry import (
        discover,
        normalize_distribution,
        plugins_named,
        split_name,
    )

    distribution, bare = split_name(name)
    wanted = None if distribution is None else normalize_distribution(distribution)
    found = [  # only the plugins of that name are imported and checked
        i
        for i in plugins_named(bare, kind)
        if wanted is None or normalize_distribution(i.distribution) == wanted
    ]
    if not found:
        infos = discover(full=False)
        installed = sorted({i.name for i in infos if kind is None or i.kind == kind})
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


def _validated(info: PluginInfo, values: dict[str, Any], option: str) -> Any:
    """``values`` validated by the plugin's Params, or a UserError naming the key."""
    from pydantic import ValidationError

    from ehcli.config.messages import describe

    cls: Any = info.cls
    try:
        return cls.Params.model_validate(values, strict=True)
    except ValidationError as exc:
        raise UserError(f"{option}: {describe(exc, cls.Params, (info.kind,))}") from None


def _details(info: PluginInfo, values: dict[str, Any] | None = None) -> dict[str, Any]:
    out = _listing(info)
    cls: Any = info.cls
    if cls is None:
        return out
    out["summary"] = _summary(cls)
    out["parameters"] = _parameters(cls)
    if info.kind == "controller":
        out["signals"] = _declared(cls.SIGNALS)
        out["needs_params"] = values or {}
        try:
            params = _validated(info, values, "--param") if values else cls.Params()
            out["needs"] = sorted(cls.needs(params))
        except UserError:
            raise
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

        at = ", ".join(f"{k} = {v!r}" for k, v in d["needs_params"].items())
        lines += ["", f"needs (with {at or 'the default parameters'})"]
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


def _param_option(help_text: str) -> Any:
    return click.option(
        "--param",
        "params",
        multiple=True,
        metavar="KEY=VALUE",
        help=help_text + " (repeatable; TOML value, else string).",
    )


@plugins.command()
@click.argument("name")
@click.option("--kind", type=_KIND, help="Controller or friction, when NAME is both.")
@_param_option("A controller parameter to give the needs at (default: the Params defaults)")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")
def show(name: str, kind: str | None, params: tuple[str, ...], as_json: bool) -> None:
    """What plugin NAME (or DIST:NAME) is: its parameters, signals or states, and needs.

    Parameters come from the plugin's Params model: type, default, unit (the
    description's trailing ", unit", or json_schema_extra={"unit": ...}),
    range and description. A controller's needs are given at the default
    parameters, or at those --param sets. Exit 1 when the plugin is broken
    (the reason is shown).

    \b
    Examples:
      ehcli plugins show alleyne-c2
      ehcli plugins show alleyne-c2 --param velocity='"kalman"'
      ehcli plugins show ehcli-builtin:lugre --json
    """
    values = _key_values(params, "--param")
    found = _find(name, kind, single=False)
    details = [_details(info, values) for info in found]
    if as_json:
        click.echo(json.dumps(details if len(details) > 1 else details[0], indent=2, default=repr))
    else:
        click.echo("\n\n".join("\n".join(_show_text(d)) for d in details))
    if any(info.cls is None for info in found):
        click.get_current_context().exit(1)


def _param_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _key_values(items: tuple[str, ...], option: str) -> dict[str, Any]:
    """``KEY=VALUE`` options as a dict, the values read as TOML (else strings)."""
    values = {}
    for item in items:
        key, equals, value = item.partition("=")
        if not equals or not key.strip():
            raise UserError(f"{option} {item!r}: expected KEY=VALUE")
        values[key.strip()] = _param_value(value.strip())
    return values


def _check_friction(name: str | None, items: tuple[str, ...]) -> tuple[Any, dict[str, Any]]:
    """The friction class ``--friction`` names (None: the suite's default) and its keys."""
    values = _key_values(items, "--friction-param")
    if name is None:
        if values:
            raise UserError("--friction-param: give the model with --friction MODEL")
        return None, {}
    (info,) = _find(name, "friction", single=True)
    if info.cls is None:
        raise UserError(f"--friction {name}: friction {info.name!r} is broken: {info.error}")
    _validated(info, values, "--friction-param")
    return info.cls, values


@plugins.command()
@click.argument("name")
@click.option("--kind", type=_KIND, help="Controller or friction, when NAME is both.")
@_param_option("A parameter for the check (default: the Params defaults)")
@click.option(
    "--friction",
    "friction_name",
    metavar="MODEL",
    help="A controller's friction model, for its feedforward and compiled step "
    "(default: none, zero friction).",
)
@click.option(
    "--friction-param",
    "friction_params",
    multiple=True,
    metavar="KEY=VALUE",
    help="A parameter of the --friction model (repeatable).",
)
@click.option(
    "--estimator",
    # [estimator] model's values (a test keeps them equal): the CLI imports no config here
    type=click.Choice(["constant-acceleration", "constant-jerk", "butterworth", "none"]),
    default="constant-acceleration",
    show_default=True,
    help="The [estimator] model a controller is checked with (none: no estimates).",
)
def check(
    name: str,
    kind: str | None,
    params: tuple[str, ...],
    friction_name: str | None,
    friction_params: tuple[str, ...],
    estimator: str,
) -> None:
    """Run the conformance suite on plugin NAME (or DIST:NAME): exit 0 pass, 1 fail.

    The suite is ehcli.api's check_controller or check_friction_model, the one
    a plugin's own tests run; a controller with a compiled step also gets
    check_compiled_step (its kernel against its numpy step, exactly), with the
    same friction model and estimator. A compiled step that is not used for
    these settings (compiled() returns None, e.g. feedforward with a friction
    model without estimate_kernel) is said, not failed.

    \b
    Examples:
      ehcli plugins check alleyne-c2 --param velocity='"kalman"'
      ehcli plugins check alleyne-c2 --param friction_feedforward=true --friction karnopp-stribeck
      ehcli plugins check pi --estimator none
      ehcli plugins check template-dahl
    """
    from ehcli.plugin.contracts import Controller, FrictionModel
    from ehcli.testing.conformance import (
        check_compiled_step,
        check_controller,
        check_friction_model,
    )

    (info,) = _find(name, kind, single=True)
    values = _key_values(params, "--param")
    label = f"{info.kind} {info.name!r} ({info.distribution} {info.version})"
    if info.cls is None:
        click.echo(f"FAIL {label}: broken: {info.error}")
        click.get_current_context().exit(1)
    cls = info.cls
    if info.kind == "friction" and (friction_name or friction_params):
        raise UserError("--friction and --friction-param are for checking a controller")
    friction, friction_values = _check_friction(friction_name, friction_params)
    if info.kind == "controller":
        _needs_an_estimator(cls, values, estimator)
    checked = []
    notes = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            # the registry loads a class only when it subclasses its kind's base
            if info.kind == "controller" and issubclass(cls, Controller):
                check_controller(
                    cls,
                    values or None,
                    friction,
                    friction_params=friction_values,
                    estimator=estimator,
                )
                checked.append("check_controller")
                if "compiled" in vars(cls):  # its own compiled step: the same numbers
                    if check_compiled_step(
                        cls,
                        values or None,
                        friction,
                        friction_values,
                        estimator=estimator,
                        required=False,
                    ):
                        checked.append("check_compiled_step")
                    else:
                        notes.append(
                            "compiled() returns None for these settings (step() runs "
                            "instead): check_compiled_step not run"
                            + ("" if friction else "; a feedforward needs --friction MODEL")
                        )
            elif info.kind == "friction" and issubclass(cls, FrictionModel):
                check_friction_model(cls, values or None)
                checked.append("check_friction_model")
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
        for note in notes:
            click.echo(f"note: {note}")
        click.echo(f"pass {label}: {', '.join(checked)}")
        return
    click.echo(failure)
    click.get_current_context().exit(1)


def _needs_an_estimator(cls: Any, values: dict[str, Any], estimator: str) -> None:
    """A UserError when the check would run without an estimator the controller needs."""
    if estimator != "none":
        return
    try:
        needs = cls.needs(cls.Params.model_validate(values))
    except Exception:  # bad parameters: the suite says so
        return
    if "estimator" in needs:
        raise UserError(
            f"--estimator none: with its {needs['estimator']} as given, the controller needs "
            "the estimator (validate refuses such an experiment); check it with one"
        )
