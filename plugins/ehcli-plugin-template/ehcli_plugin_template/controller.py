"""``template-pressure``: proportional pressure feedback, a controller to start from.

    x3d = F_d / A,   e3 = x3 - x3d
    u   = (lam x3 / (c sqrt(Ps - |x3|)) - Kp e3) / K

The first term opens the spool just enough to make up the leakage at the
current pressure; the second closes the pressure loop.
"""

import numpy as np
from pydantic import Field

from ehcli.api import Controller, PluginParams

__all__ = ["PressureFeedback"]


class PressureFeedback(Controller):
    """Proportional pressure feedback with leakage feedforward."""

    api_version = "2.0"

    # every key of the [controller] table but `model`; unknown keys are refused
    class Params(PluginParams):
        Kp: float = Field(1.0e-11, gt=0.0, description="pressure-error gain, m/Pa")

    def __init__(self, params, plant, friction, n, dt):
        super().__init__(params, plant, friction, n, dt)
        self._error = np.zeros(n)  # state lives in arrays of shape (n,): one per case

    def step(self, t, meas, ref):
        p, plant = self.params, self.plant
        e3 = meas.p_load - ref.F_d / plant.A
        root = np.sqrt(np.maximum(plant.Ps - np.abs(meas.p_load), plant.eps))
        leakage = plant.lam * meas.p_load / (plant.c_pos * root)
        self._error = e3
        return (leakage - p.Kp * e3) / plant.K

    def signals(self):
        # recorded as ctrl.e3 in the time series
        return {"e3": self._error}
