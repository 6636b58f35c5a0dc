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

from collections.abc import Sequence
from typing import Any, Literal, overload

from pydantic import BaseModel, ValidationError

from ehcli.config.messages import describe
from ehcli.config.tables import PluginTable
from ehcli.errors import UserError
from ehcli.plugin.contracts import Controller, ExperimentContext, FrictionModel
from ehcli.plugin.registry import load_plugin, split_name

__all__ = ["check_needs", "check_plugin_context", "model_subtables", "plugin_params"]


def model_subtables(table: PluginTable) -> dict[str, dict[str, Any]]:
    """The table's subtables, by model name."""
    return {
        name: value for name, value in (table.model_extra or {}).items() if isinstance(value, dict)
    }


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
        ``Params`` that is wrong, or a key given both in ``[kind]`` and in
        ``[kind.<model>]``.
    """
    cls = load_plugin(kind, table.model, f"{where}: [{kind}] model", prefer)
    chosen = split_name(table.model)[1]  # "dist:name" chooses a name's distribution
    extras = dict(table.model_extra or {})
    keys = {key: value for key, value in extras.items() if not isinstance(value, dict)}
    for name, subtable in model_subtables(table).items():
        sub_cls = load_plugin(
            kind, name, f"{where}: [{kind}.{name}] (a subtable must name a {kind} model)", prefer
        )
        if name == chosen:
            twice = sorted(set(keys) & set(subtable))
            if twice:
                raise UserError(
                    f"{where}: [{kind}] {twice[0]} and [{kind}.{name}] {twice[0]}: "
                    "the same key twice; keep one of them"
                )
        try:
            sub_cls.Params.model_validate(
                {**keys, **subtable} if name == chosen else subtable, strict=True
            )
        except ValidationError as exc:
            raise UserError(
                f"{where}: {describe(exc, sub_cls.Params, (f'{kind}.{name}',))}"
            ) from None
        if name == chosen:
            keys.update(subtable)
    try:
        return cls, cls.Params.model_validate(keys, strict=True)
    except ValidationError as exc:
        raise UserError(f"{where}: {describe(exc, cls.Params, (kind,))}") from None


def check_plugin_context(
    kind: str,
    cls: type[Controller] | type[FrictionModel],
    params: BaseModel,
    context: ExperimentContext,
    where: str,
) -> None:
    """A UserError naming the key when the plugin finds its parameters wrong here."""
    problems = cls.check_context(params, context)
    if problems:
        key, message = next(iter(problems.items()))
        raise UserError(f"{where}: [{kind}] {key}: {message}")


#: How an experiment provides each need, for the message when it does not.
_MISSING_NEED = {
    "estimator": ('[estimator] model is "none"', 'set it to "constant-acceleration"'),
    "true_state": ("a replay has no true state", "take a measured or estimated velocity"),
}


def check_needs(
    model: str, cls: type[Controller], params: BaseModel, context: ExperimentContext, where: str
) -> None:
    """A UserError when controller ``model`` needs what the experiment does not give."""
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
        raise UserError(
            f"{where}: [controller] {needs[need]}: {model!r} then needs the "
            f"{need.replace('_', ' ')}, but {reason}; {fix}"
        )
