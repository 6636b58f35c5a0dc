"""``template-pressure``: proportional pressure feedback, a controller to start from.

    x3d = F_d / A,   e3 = x3 - x3d
    u   = (lam x3 / (c sqrt(Ps - |x3|)) - Kp e3) / K

The first term opens the spool just enough to make up the leakage at the
current pressure; the second closes the pressure loop.

It has a compiled step too (plugin API 2.1, optional): the same law for one
case in numba, which the loop calls for every sample without Python. The
kernel does ``step()``'s arithmetic in ``step()``'s order, so that both give
the same numbers to the bit (``check_compiled_step`` in the tests).
"""

import numpy as np
from pydantic import Field

from ehcli.api import (
    CONTROLLER_INPUTS,
    CompiledStep,
    Controller,
    Measurement,
    PluginParams,
    ReferenceSample,
    Signal,
    controller_kernel,
)

__all__ = ["PressureFeedback"]

# where the kernel's inputs are: module constants, frozen into the kernel when it compiles
_P_LOAD = CONTROLLER_INPUTS.index("p_load")
_F_D = CONTROLLER_INPUTS.index("F_d")
#: The columns of the kernel's params rows (CompiledStep.params), in order.
_PARAMS = ("A", "Ps", "eps", "lam", "c_pos", "K", "Kp")


@controller_kernel
def _pressure_kernel(
    t: float,
    inputs: np.ndarray,
    params: np.ndarray,
    state: np.ndarray,
    out: np.ndarray,
    estimate: int,
    friction_params: np.ndarray,
) -> None:
    # inputs: this sample's CONTROLLER_INPUTS; params: this case's row, in _PARAMS' order;
    # state: this case's state row (none here); estimate, friction_params: for feedforward
    A, Ps, eps, lam, c_pos, K, Kp = (
        params[0],
        params[1],
        params[2],
        params[3],
        params[4],
        params[5],
        params[6],
    )
    p_load = inputs[_P_LOAD]
    e3 = p_load - inputs[_F_D] / A
    root = np.sqrt(max(Ps - abs(p_load), eps))
    leakage = lam * p_load / (c_pos * root)
    out[0] = (leakage - Kp * e3) / K  # the command u [V]
    out[1] = e3  # signal e3, in the slot CompiledStep.signals gives it


class PressureFeedback(Controller):
    """Proportional pressure feedback with leakage feedforward."""

    # the plugin API this class is written for (2.1: compiled steps); pyproject.toml
    # requires the ehcli that has it (ehcli>=0.3)
    api_version = "2.1"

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

    def compiled(self) -> CompiledStep:
        """The same law as a compiled step: one params row per case, no state."""
        plant, n = self.plant, self.n
        columns = [getattr(plant, name) for name in _PARAMS[:-1]] + [self.params.Kp]
        params = np.column_stack([np.broadcast_to(c, (n,)) for c in columns])
        return CompiledStep(_pressure_kernel, params, np.zeros((n, 0)), signals=(("e3", 1),))
