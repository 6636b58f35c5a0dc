"""``pi``: linear PI on the force error, force measured as A p_load (the baseline).

    e = F_d - A p_load,     u = Kp e + Ki ∫ e dt

The integral is frozen while the command is saturated in the direction
that would wind it up further (conditional integration). The law is
:mod:`ehcli_builtin.compiled_steps`' kernel, which both loops run.
"""

import numpy as np
from pydantic import BaseModel, Field

from ehcli.api import (
    CompiledStep,
    Controller,
    ExperimentContext,
    LowPass,
    Measurement,
    PluginParams,
    ReferenceSample,
    Signal,
)

from .compiled_steps import pi_step
from .rows import INPUTS, pack_inputs

__all__ = ["PIForce", "PIParams"]


class PIParams(PluginParams):
    """The ``pi`` table: the two gains and the pressure filter."""

    Kp: float = Field(2.0e-3, ge=0.0, description="proportional gain, V/N")
    Ki: float = Field(0.5, ge=0.0, description="integral gain, V/(N s)")
    pressure_cutoff: float = Field(0.0, ge=0.0, description="Hz, 0 = unfiltered")


class PIForce(Controller):
    """Linear PI force controller on the pressure-derived force."""

    api_version = "2.1"
    Params = PIParams

    SIGNALS = {"error": Signal("N", "force", "e"), "integral": Signal("N s", "integral", "∫e dt")}

    @classmethod
    def check_context(cls, params: BaseModel, context: ExperimentContext) -> dict[str, str]:
        """The pressure filter's cut-off below the Nyquist frequency."""
        return context.cutoffs_below_nyquist(params, "pressure_cutoff")

    def setup(self) -> None:
        super().setup()
        params, n, dt = self.params, self.n, self.dt
        self.pressure_filter = LowPass(params.pressure_cutoff, 1.0 / dt, n)
        # the law is its kernel (compiled_steps._pi): the numpy step runs it over the batch
        self._law = pi_step(self)
        self._state = self._law.state.copy()
        self._inputs = np.zeros((n, INPUTS.width))
        self._out = np.zeros((n, self._law.outputs))

    def step(self, t: float, meas: Measurement, ref: ReferenceSample) -> np.ndarray:
        inputs = pack_inputs(meas, ref, self._inputs)
        self._law.kernel.each_case(t, inputs, self._law.params, self._state, self._out)
        return self._out[:, 0].copy()

    def signals(self) -> dict[str, np.ndarray]:
        return {name: self._out[:, slot].copy() for name, slot in self._law.signals}

    def compiled(self) -> CompiledStep:
        """The same law for the compiled loop (:mod:`ehcli_builtin.compiled_steps`)."""
        return pi_step(self)
