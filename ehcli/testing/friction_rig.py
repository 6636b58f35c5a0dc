"""A friction test rig made of the plant itself: constant force, no spring, no hydraulics.

With ``a = 0``, ``lam = 0`` and the valve shut, the load pressure stays at its
initial value, so the mass feels the constant force ``A p_load``, a damper
``b`` and the friction model under test, integrated by the plant's own
compiled RK4 loop (stick mode and internal states included). Used by the
friction tests and by ``make docs`` for the steady-state curves.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from ehcli.config import Case, ExperimentFile, PlantTable
from ehcli.config.tables import ExperimentTable, FrictionTable, PluginTable
from ehcli.engine.loop import BatchResult, simulate_batch
from ehcli.plugin.contracts import stack_params
from ehcli.plugin.plant_params import PRESETS
from ehcli.plugin.registry import load_plugin

__all__ = ["friction_law", "run_rig", "steady_friction"]

_A = PRESETS["alleyne2000"]["A"]


def friction_law(model: str, params: dict[str, Any]) -> Callable[[np.ndarray], np.ndarray]:
    """The model's configured steady-state law ``F(v)`` (its ``estimate``), for arrays v."""
    cls = load_plugin("friction", model, "friction rig")
    return cls(stack_params([cls.Params(**params)]), 1).estimate


def run_rig(
    model: str,
    params: dict[str, Any],
    forces: npt.ArrayLike,
    velocities: npt.ArrayLike | None = None,
    damper: float = 0.0,
    duration: float = 1.0,
    substeps: int = 10,
) -> BatchResult:
    """Apply constant forces [N] (one case each) to the 24 kg mass, from velocities [m/s].

    Returns the batch's recorded columns; ``friction`` is the model's force.
    """
    force_values = np.atleast_1d(np.asarray(forces, dtype=float))
    velocity_values = (
        np.zeros_like(force_values) if velocities is None else np.asarray(velocities, float)
    )
    friction_cls = load_plugin("friction", model, "friction rig")
    friction_params = friction_cls.Params(**params)
    controller_cls = load_plugin("controller", "ehcli:open-loop", "friction rig")
    cases = []
    for i, (force, velocity) in enumerate(zip(force_values, velocity_values, strict=True)):
        plant = PlantTable(
            k=0.0, b=damper, a=0.0, lam=0.0, x0=[0.0, float(velocity), float(force) / _A, 0.0]
        )
        config = ExperimentFile(
            experiment=ExperimentTable(name="friction-rig", duration=duration, substeps=substeps),
            plant=plant,
            friction=FrictionTable(model=model, **params),
            controller=PluginTable(model="ehcli:open-loop"),
        )
        cases.append(
            Case(
                i,
                {},
                config,
                controller_cls,
                controller_cls.Params(),
                friction_cls,
                friction_params,
            )
        )
    return simulate_batch(cases)


def steady_friction(
    model: str,
    params: dict[str, Any],
    velocities: npt.ArrayLike,
    damper: float = 2.0e4,
    duration: float = 0.2,
) -> tuple[np.ndarray, np.ndarray]:
    """Simulated steady sliding friction at the given velocities.

    A stiff damper makes every steady state stable, the Stribeck curve's
    negative slope included: the applied force ``b v + F(v)`` holds the mass
    at ``v``. Returns the final velocities [m/s] and friction forces [N].
    """
    speeds = np.asarray(velocities, dtype=float)
    forces = damper * speeds + friction_law(model, params)(speeds)
    result = run_rig(model, params, forces, speeds, damper=damper, duration=duration)
    return result.columns["v"][-1], result.columns["friction"][-1]
