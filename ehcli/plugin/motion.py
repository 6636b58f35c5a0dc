"""The force on the environment from its motion: the paper's F̂ without a load cell."""

from __future__ import annotations

import numpy as np

__all__ = ["force_from_motion"]


def force_from_motion(environment, x, v, a) -> np.ndarray:
    """Force [N] the mass-spring-damper feels, from its motion.

    ``F = m x'' + k x + b x'`` (paper section 4, docs/model.md eq. 4 without
    friction): the rig had no load cell, so the force is estimated from the
    position and its derivatives.

    Parameters
    ----------
    environment : object with ``m, k, b``
        Mass [kg], stiffness [N/m], damping [N s/m]; floats or arrays of
        shape ``(n,)`` (a :class:`~ehcli.api.PlantParams`, say).
    x, v, a : float or ndarray, shape (n,) or (samples, n)
        Position [m], velocity [m/s], acceleration [m/s^2].

    Returns
    -------
    ndarray
        Force [N], broadcast over the inputs.
    """
    return environment.m * a + environment.k * x + environment.b * v
