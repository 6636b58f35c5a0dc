"""``[controller]`` and ``[friction]``: a plugin's table, validated by the plugin.

A table holds ``model`` and the chosen model's keys. A subtable named after a
model (``[friction.lugre]``) holds keys for that model only: used when it is
chosen, validated against it either way, so that a sweep over
``friction.model`` can carry every model's parameters in one file. A key may
be given once: in the table or in the chosen model's subtable, not both.

After its ``Params``, a plugin checks its parameters against the experiment
(:meth:`~ehcli.api.Controller.check_context`), and a controller's
:meth:`~ehcli.api.Controller.needs` must be met by the experiment.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any, Literal, overload

from pydantic import BaseModel, ValidationError

from ehcli.config.messages import describe
from ehcli.config.tables import PluginTable
from ehcli.errors import UserError
from ehcli.plugin.contracts import Controller, ExperimentContext, FrictionModel
from ehcli.plugin.registry import (
    PluginInfo,
    normalize_distribution,
    resolve_plugin,
    split_name,
)

__all__ = [
    "check_needs",
    "check_plugin_context",
    "key_table",
    "model_subtables",
    "plugin_params",
    "selects_subtable",
    "subtable_label",
]


def model_subtables(table: PluginTable) -> dict[str, dict[str, Any]]:
    """The table's subtables, by model name."""
    return {
        name: value for name, value in (table.model_extra or {}).items() if isinstance(value, dict)
    }


def subtable_label(kind: str, name: str) -> str:
    """``kind.name`` as TOML spells the table: ``friction."dist:dahl"`` for a ``dist:name``."""
    return f"{kind}.{name}" if re.fullmatch(r"[A-Za-z0-9_-]+", name) else f'{kind}."{name}"'


def _names_chosen(name: str, chosen: PluginInfo) -> bool:
    """Whether subtable ``name`` (``name`` or ``dist:name``) means the ``chosen`` plugin."""
    distribution, bare = split_name(name)
    return bare == chosen.name and (
        distribution is None
        or normalize_distribution(distribution) == normalize_distribution(chosen.distribution)
    )


def selects_subtable(kind: str, model: str, name: str, prefer: Sequence[str] = ()) -> bool:
    """Whether ``model = "<model>"`` makes ``[kind.<name>]`` the chosen model's subtable.

    ``name`` and ``model`` may each be bare or ``dist:name``: ``[friction.dahl]`` is
    the subtable of ``model = "my-dist:dahl"``, and ``[friction."my-dist:dahl"]``
    that of ``model = "dahl"`` when ``dahl`` is my-dist's. A model that does not
    resolve (unknown, broken, ambiguous) is compared by its bare name.
    """
    try:
        chosen = resolve_plugin(kind, model, kind, prefer)
    except UserError:
        return split_name(model)[1] == split_name(name)[1]
    return _names_chosen(name, chosen)


def _subtables(
    kind: str, table: PluginTable, where: str, prefer: Sequence[str]
) -> tuple[PluginInfo, list[tuple[str, dict[str, Any], PluginInfo]]]:
    """The chosen plugin, and each subtable with the plugin it names."""
    chosen = resolve_plugin(kind, table.model, f"{where}: [{kind}] model", prefer)
    found = []
    for name, subtable in model_subtables(table).items():
        info = (
            chosen
            if _names_chosen(name, chosen)
            else resolve_plugin(
                kind,
                name,
                f"{where}: [{subtable_label(kind, name)}] (a subtable must name a {kind} model)",
                prefer,
            )
        )
        found.append((name, subtable, info))
    return chosen, found


@overload
def plugin_params(
    kind: Literal["controller"], table: PluginTable, where: str, prefer: Sequence[str] = ()
) -> tuple[type[Controller], BaseModel]: ...


@overload
def plugin_params(
    kind: Literal["friction"], table: PluginTable, where: str, prefer: Sequence[str] = ()
) -> tuple[type[FrictionModel], BaseModel]: ...


@overload
def plugin_params(
    kind: str, table: PluginTable, where: str, prefer: Sequence[str] = ()
) -> tuple[type[Controller] | type[FrictionModel], BaseModel]: ...


def plugin_params(
    kind: str, table: PluginTable, where: str, prefer: Sequence[str] = ()
) -> tuple[type[Controller] | type[FrictionModel], BaseModel]:
    """The plugin class chosen by ``table.model`` and its validated parameters.

    Parameters
    ----------
    kind : {"controller", "friction"}
    table : PluginTable
        The validated table (``model`` and the plugin's keys, subtables).
    where : str
        File (and case) for messages.
    prefer : sequence of str
        ``[plugins] prefer``: distributions to take a name from, first wins,
        when several offer it.

    Returns
    -------
    cls : type of Controller or FrictionModel
        The plugin class (a Controller for ``"controller"``).
    params : pydantic.BaseModel
        The table's keys validated by ``cls.Params``.

    Raises
    ------
    UserError
        Naming the table and key: an unknown model, a key of the model's
        ``Params`` that is wrong, or a key given twice: in ``[kind]`` and in
        ``[kind.<model>]``, or in two spellings of the model's subtable
        (``[friction.dahl]`` and ``[friction."dist:dahl"]``).
    """
    chosen, subtables = _subtables(kind, table, where, prefer)
    cls = chosen.cls
    assert cls is not None  # resolve_plugin refuses a broken plugin
    keys = {k: v for k, v in (table.model_extra or {}).items() if not isinstance(v, dict)}
    given = {key: f"[{kind}]" for key in keys}  # key -> where it was given
    for name, subtable, info in subtables:
        label = subtable_label(kind, name)
        if info is chosen:
            twice = sorted(set(given) & set(subtable))
            if twice:
                raise UserError(
                    f"{where}: {given[twice[0]]} {twice[0]} and [{label}] {twice[0]}: "
                    "the same key twice; keep one of them"
                )
        assert info.cls is not None
        try:
            info.cls.Params.model_validate(
                {**keys, **subtable} if info is chosen else subtable, strict=True
            )
        except ValidationError as exc:
            raise UserError(f"{where}: {describe(exc, info.cls.Params, (label,))}") from None
        if info is chosen:
            keys.update(subtable)
            given.update({key: f"[{label}]" for key in subtable})
    try:
        return cls, cls.Params.model_validate(keys, strict=True)
    except ValidationError as exc:
        raise UserError(f"{where}: {describe(exc, cls.Params, (kind,))}") from None


def key_table(kind: str, table: PluginTable, key: str, prefer: Sequence[str] = ()) -> str:
    """Where the chosen model's ``key`` was given: ``[kind.<model>]``, else ``[kind]``."""
    try:
        chosen, subtables = _subtables(kind, table, kind, prefer)
    except UserError:  # a model that does not resolve has no subtable of its own
        return f"[{kind}]"
    for name, subtable, info in subtables:
        if info is chosen and key in subtable:
            return f"[{subtable_label(kind, name)}]"
    return f"[{kind}]"


def check_plugin_context(
    kind: str,
    table: PluginTable,
    cls: type[Controller] | type[FrictionModel],
    params: BaseModel,
    context: ExperimentContext,
    where: str,
    prefer: Sequence[str] = (),
) -> None:
    """A UserError naming the key (in its table) when the plugin finds its parameters
    wrong here."""
    problems = cls.check_context(params, context)
    if problems:
        key, message = next(iter(problems.items()))
        raise UserError(f"{where}: {key_table(kind, table, key, prefer)} {key}: {message}")


#: How an experiment provides each need, for the message when it does not.
_MISSING_NEED = {
    "estimator": ('[estimator] model is "none"', 'set it to "constant-acceleration"'),
    "true_state": ("a replay has no true state", "take a measured or estimated velocity"),
}


def check_needs(
    table: PluginTable,
    cls: type[Controller],
    params: BaseModel,
    context: ExperimentContext,
    where: str,
    prefer: Sequence[str] = (),
) -> None:
    """A UserError when the controller of ``table`` needs what the experiment does not give."""
    needs = cls.needs(params)
    unmet = [
        need
        for need, missing in (
            ("estimator", context.estimator == "none"),
            ("true_state", context.source == "replay"),
        )
        if need in needs and missing
    ]
    if unmet:
        need = unmet[0]
        reason, fix = _MISSING_NEED[need]
        key = needs[need]
        raise UserError(
            f"{where}: {key_table('controller', table, key, prefer)} {key}: "
            f"{table.model!r} then needs the "
            f"{need.replace('_', ' ')}, but {reason}; {fix}"
        )
