"""A commented starter experiment file, for ``ehcli new``.

Every table a first experiment needs, each key with its value, unit and
meaning (from the core tables' and the chosen plugins' declarations, as
``ehcli plugins show`` prints them), and a commented ``[sweep]`` to start a
sweep from. The file validates and runs as written (a plugin key that has no
default is left commented, for the user to fill in: :attr:`Starter.missing`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from ehcli.config.tables import EstimatorTable, ExperimentTable
from ehcli.config.units import field_unit

__all__ = ["Starter", "experiment_name", "key_lines", "starter_experiment"]

#: What a starter file runs when no controller or friction model is named.
DEFAULT_CONTROLLER = "alleyne-c2"
DEFAULT_FRICTION = "none"


@dataclass
class Starter:
    """A starter file's text, and the plugin keys it leaves for the user (no default)."""

    text: str
    missing: list[str]


def experiment_name(stem: str) -> str:
    """A valid ``[experiment] name`` made from a file's stem (``my run`` -> ``my-run``)."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "-", stem).lstrip("._-")
    return name[:120] or "my-experiment"


def _toml_value(value: Any) -> str:
    """``value`` as TOML writes it (strings quoted, floats exact, lists inline)."""
    import tomli_w

    return tomli_w.dumps({"v": value}).split("=", 1)[1].strip()


def key_lines(params: type[BaseModel], width: int = 30) -> tuple[list[str], list[str]]:
    """One line per field: ``key = default  # unit, description``; the keys without a default."""
    lines, missing = [], []
    for name, field in params.model_fields.items():
        unit, description = field_unit(field)
        remark = ", ".join(part for part in (unit if unit != "-" else "", description) if part)
        default = field.get_default(call_default_factory=True)
        if default is PydanticUndefined:
            missing.append(name)
            lines.append(f"# {name} = ...".ljust(width) + f"  # REQUIRED, no default: {remark}")
        elif default is None:
            lines.append(f"# {name} = ...".ljust(width) + f"  # optional: {remark}".rstrip(": "))
        else:
            line = f"{name} = {_toml_value(default)}"
            lines.append(f"{line.ljust(width)}  # {remark}" if remark else line)
    return lines, missing


def _default(table: type[BaseModel], key: str) -> str:
    """A core table's default for ``key``, as TOML (the starter writes what ehcli would use)."""
    return _toml_value(table.model_fields[key].default)


def _sweep_example(params: type[BaseModel]) -> str:
    """A ``grid`` line over the controller's first gain (or first positive float key)."""
    floats = [
        (name, field.default)
        for name, field in params.model_fields.items()
        if isinstance(field.default, float)
        and not isinstance(field.default, bool)
        and field.default > 0.0
    ]
    gains = [f for f in floats if "gain" in (params.model_fields[f[0]].description or "")]
    chosen = (gains or floats or [("K3", 2e-11)])[0]
    name, value = chosen
    values = ", ".join(_toml_value(v) for v in (value * 0.5, value, value * 1.5))
    return f'# grid = {{ "controller.{name}" = [{values}] }}'


def _padded(line: str, comment: str, width: int = 30) -> str:
    """``line``, then ``# comment`` from column ``width + 2`` on."""
    return f"{line.ljust(width)}  # {comment}"


def starter_experiment(
    name: str,
    controller: str = DEFAULT_CONTROLLER,
    friction: str = DEFAULT_FRICTION,
    path: str | None = None,
) -> Starter:
    """The text of a commented experiment file that runs ``controller`` on the simulated rig.

    Parameters
    ----------
    name : str
        ``[experiment] name`` (the store is ``results/<name>``).
    controller, friction : str
        Installed plugin names (``ehcli plugins``).
    path : str, optional
        The file as the user will name it, for the commands in its header
        (default ``<name>.toml``).

    Returns
    -------
    Starter

    Raises
    ------
    UserError
        When a plugin is not installed (naming the closest installed one).
    """
    from ehcli.plugin.registry import load_plugin

    controller_cls = load_plugin("controller", controller, "--controller")
    friction_cls = load_plugin("friction", friction, "--friction")
    controller_lines, missing = key_lines(controller_cls.Params)
    friction_lines, friction_missing = key_lines(friction_cls.Params)
    summary = (controller_cls.__doc__ or "").strip().splitlines()[0].replace("``", "")
    path = path or f"{name}.toml"
    rate_lines = "\n".join(
        [
            _padded(
                f"sample_rate = {_default(ExperimentTable, 'sample_rate')}", "Hz, the controller's"
            ),
            _padded(f"substeps = {_default(ExperimentTable, 'substeps')}", "RK4 steps per period"),
        ]
    )
    bandwidth_line = _padded(
        f"bandwidth = {_default(EstimatorTable, 'bandwidth')}", "Hz, where the filter's poles are"
    )
    friction_model = _padded(f"model = {_toml_value(friction)}", "see `ehcli plugins`")
    if friction == "none":  # the paper's friction, a line away
        friction_model += "\n" + _padded(
            '# model = "karnopp-stribeck"', "the paper's (Table 1 III); with it, consider"
        )
        friction_model += "\n" + _padded("#", "[controller] friction_feedforward = true")
    controller_model = _padded(f"model = {_toml_value(controller)}", "see `ehcli plugins`")
    text = f"""\
# {name}: {controller} on the simulated rig of Alleyne & Liu (2000), written by `ehcli new`.
# {summary}
#
#   ehcli validate {path}
#   ehcli run {path} --plot          results/{name}/ and its plot.png
#   ehcli plugins show {controller}          what each [controller] key means
#
# Every key below is at its default: change any, remove any. Units are SI.

[experiment]
name = {_toml_value(name)}
duration = 10.0                 # s, of every case
{rate_lines}
seed = 1                        # seeds every case's sensor noise

[plant]
preset = "alleyne2000"          # the paper's Table 1 (docs/model.md section 7)
# c_neg = 6.4e9                 # any parameter by its docs/model.md name overrides the preset

[friction]
{chr(10).join([friction_model, *friction_lines])}

[sensors]
position_noise = 1.0e-6         # m, standard deviation of the position's Gaussian noise
pressure_noise = 2.0e4          # Pa
spool_noise = 1.0e-7            # m

[estimator]                     # x, x', x'' and the force m x'' + k x + b x' from the position
model = "constant-acceleration" # a Kalman filter; or constant-jerk, butterworth, none
{bandwidth_line}

[reference]                     # the desired force F_d
kind = "sine"                   # constant | sine | square | step
offset = 1000.0                 # N
amplitude = 131.0               # N
frequency = 1.0                 # Hz
start = 2.0                     # s; before it F_d holds the offset

[controller]
{chr(10).join([controller_model, *controller_lines])}

[metrics]
start = 5.0                     # s: the metrics are taken over [start, duration)

[output]
timeseries = "auto"             # every case's time series up to 100 cases; "all", "none", "first N"

# [sweep]                       # uncomment for several cases: grid x zip x random,
{_sweep_example(controller_cls.Params)}
# repeat = 4                    # each point 4 times, with its own noise: then
#                               # ehcli compare results/{name} --group-by
"""
    return Starter(
        text, [f"[controller] {m}" for m in missing] + [f"[friction] {m}" for m in friction_missing]
    )
