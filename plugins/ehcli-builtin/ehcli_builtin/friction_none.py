"""``none``: no friction."""

import numpy as np

from ehcli.plugin.contracts import FrictionModel, PluginParams, friction_kernel

__all__ = ["NoFriction"]


@friction_kernel
def _no_friction(v, f_other, z, params, out):
    out[0] = 0.0
    out[1] = 0.0


class NoFriction(FrictionModel):
    """No friction: F_f = 0."""

    class Params(PluginParams):
        pass

    kernel = _no_friction

    def estimate(self, v):
        return np.zeros(np.shape(v))
