"""The force on the environment from its motion: the paper's F̂ without a load cell."""

from __future__ import annotations

from typing import Protocol, overload

import numpy as np

__all__ = ["Environment", "force_from_motion"]


class Environment(Protocol):
    """What :func:`force_from_motion` reads: mass, stiffness and damping, by name.

    Floats or arrays of shape ``(n,)``, e.g. a :class:`~ehcli.api.PlantParams`.
    """

    @property
    def m(self) -> float | np.ndarray:
        """Mass [kg]."""
        ...

    @property
    def k(self) -> float | np.ndarray:
        """Stiffness [N/m]."""
        ...

    @property
    def b(self) -> float | np.ndarray:
        """Damping [N s/m]."""
        ...


@overload
def force_from_motion(
    environment: Environment, x: np.ndarray, v: np.ndarray, a: np.ndarray
) -> np.ndarray: ...


@overload
def force_from_motion(
    environment: Environment,
    x: float | np.ndarray,
    v: float | np.ndarray,
    a: float | np.ndarray,
) -> float | np.ndarray: ...


def force_from_motion(
    environment: Environment,
    x: float | np.ndarray,
    v: float | np.ndarray,
    a: float | np.ndarray,
) -> float | np.ndarray:
    """Force [N] the mass-spring-damper feels, from its motion.

    ``F = m x'' + k x + b x'`` (paper section 4, docs/model.md eq. 4 without
    friction): the rig had no load cell, so the force is estimated from the
    position and its derivatives.

    Parameters
    ----------
    environment : Environment
        An object with ``m, k, b``: mass [kg], stiffness [N/m], damping
        [N s/m]; floats or arrays of shape ``(n,)`` (a
        :class:`~ehcli.api.PlantParams`, say).
    x, v, a : float or ndarray, shape (n,) or (samples, n)
        Position [m], velocity [m/s], acceleration [m/s^2].

    Returns
    -------
    float or ndarray
        Force [N], broadcast over the inputs (an ndarray when they are arrays).
    """
    return environment.m * a + environment.k * x + environment.b * v
