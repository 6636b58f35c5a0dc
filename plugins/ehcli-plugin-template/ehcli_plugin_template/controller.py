"""``template-pressure``: proportional pressure feedback, a controller to start from.

    x3d = F_d / A,   e3 = x3 - x3d
    u   = (lam x3 / (c sqrt(Ps - |x3|)) - Kp e3) / K

The first term opens the spool just enough to make up the leakage at the
current pressure; the second closes the pressure loop.
"""

import numpy as np
from pydantic import Field

from ehcli.api import (
    Controller,
    Measurement,
    PluginParams,
    ReferenceSample,
    Signal,
)

__all__ = ["PressureFeedback"]


class PressureFeedback(Controller):
    """Proportional pressure feedback with leakage feedforward."""

    # the plugin API this class is written for: ehcli refuses another major version
    api_version = "2.0"

    # every key of the [controller] table but `model`; unknown keys are refused.
    # A description ending in ", unit" gives `ehcli plugins show` the unit.
    class Params(PluginParams):
        Kp: float = Field(default=1.0e-11, gt=0.0, description="pressure-error gain, m/Pa")

    # what signals() returns, with units and plot axes: recorded as ctrl.e3
    SIGNALS = {"e3": Signal("Pa", group="pressure error", label="e3")}

    # params: the [controller] keys stacked over the batch (a float key: an array (n,))
    def setup(self) -> None:
        super().setup()
        n = self.n
        self._error = np.zeros(n)  # state lives in arrays of shape (n,): one per case

    def step(self, t: float, meas: Measurement, ref: ReferenceSample) -> np.ndarray:
        p, plant = self.params, self.plant
        e3 = meas.p_load - ref.F_d / plant.A
        root = np.sqrt(np.maximum(plant.Ps - np.abs(meas.p_load), plant.eps))
        leakage = plant.lam * meas.p_load / (plant.c_pos * root)
        self._error = e3
        return (leakage - p.Kp * e3) / plant.K

    def signals(self) -> dict[str, np.ndarray]:
        return {"e3": self._error}
