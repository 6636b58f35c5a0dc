"""The ``pi`` controller's law, as its per-case kernel (the force controllers': :mod:`.force_law`).

Both loops run it: the compiled loop for each case and sample, and
:class:`ehcli_builtin.pi.PIForce`'s numpy ``step`` over the batch
(``each_case``).
"""

from typing import Any

import numpy as np

from ehcli.api import (
    LOWPASS_COEFFICIENTS,
    LOWPASS_STATES,
    CompiledStep,
    controller_kernel,
    lowpass_step,
    pack_lowpass,
)

from .rows import INPUTS, Row

__all__ = ["pi_step"]

IN = INPUTS.at
PI_PARAMS = Row("PIParams", ["A", "Kp", "Ki", "u_max", "dt", ("pressure_lp", LOWPASS_COEFFICIENTS)])
PI_STATE = Row("PIState", [("pressure", LOWPASS_STATES), "integral"])
P, S = PI_PARAMS.at, PI_STATE.at


@controller_kernel
def _pi(
    t: float, inputs: Any, p: Any, s: Any, out: Any, estimate: int, friction_params: Any
) -> None:
    # e = F_d - A p_load (filtered),  u = Kp e + Ki integral
    error = inputs[IN.F_d] - p[P.A] * lowpass_step(
        inputs[IN.p_load], p, P.pressure_lp, s, S.pressure
    )
    u = p[P.Kp] * error + p[P.Ki] * s[S.integral]
    u_max = p[P.u_max]
    winding_up = (u >= u_max and error > 0.0) or (u <= -u_max and error < 0.0)
    # conditional integration: frozen while saturated in the winding direction
    s[S.integral] = s[S.integral] + (0.0 if winding_up else error * p[P.dt])
    out[0] = u
    out[1] = error
    out[2] = s[S.integral]


def pi_step(controller: Any) -> CompiledStep:
    """The compiled step of a ``pi`` controller after its ``setup()``."""
    params, plant, n = controller.params, controller.plant, controller.n
    values = {
        "A": plant.A,
        "Kp": params.Kp,
        "Ki": params.Ki,
        "u_max": plant.u_max,
        "dt": controller.dt,
        "pressure_lp": pack_lowpass(controller.pressure_filter),
    }
    state = np.zeros((n, PI_STATE.width))
    return CompiledStep(_pi, PI_PARAMS.pack(n, values), state, (("error", 1), ("integral", 2)))
