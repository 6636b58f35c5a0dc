"""ehcli.testing's conformance suite over every built-in plugin, and against broken ones."""

import numpy as np
import pytest

from ehcli.plugin.contracts import Controller, PluginParams
from ehcli.plugin.registry import discover
from ehcli.testing import check_controller, check_friction_model

BUILTIN = [info for info in discover() if info.distribution == "ehcli-builtin"]
CONTROLLERS = [i for i in BUILTIN if i.kind == "controller"]
FRICTION = [i for i in BUILTIN if i.kind == "friction"]


@pytest.mark.parametrize("info", CONTROLLERS, ids=[i.name for i in CONTROLLERS])
def test_builtin_controllers_conform(info):
    check_controller(info.cls)


@pytest.mark.parametrize("info", FRICTION, ids=[i.name for i in FRICTION])
def test_builtin_friction_models_conform(info):
    check_friction_model(info.cls)


class MixesCases(Controller):
    """Uses the batch mean: its batched result differs from a per-case loop."""

    class Params(PluginParams):
        gain: float = 1e-6

    def step(self, t, meas, ref):
        return np.full(self.n, np.mean(meas.p_load) * self.params.gain[0])


class WrongShape(Controller):
    class Params(PluginParams):
        pass

    def step(self, t, meas, ref):
        return np.zeros(self.n + 1)


class Mutates(Controller):
    class Params(PluginParams):
        pass

    def step(self, t, meas, ref):
        meas.x *= 2.0
        return np.zeros(self.n)


class LaxParams(Controller):
    class Params(PluginParams):
        model_config = {"extra": "allow"}

    def step(self, t, meas, ref):
        return np.zeros(self.n)


class OldApi(Controller):
    api_version = "0.3"

    def step(self, t, meas, ref):
        return np.zeros(self.n)


@pytest.mark.parametrize("plugin, message", [
    (MixesCases, "mixes cases"), (WrongShape, "returned shape"), (Mutates, "changed its inputs"),
    (LaxParams, "accepts an unknown key"), (OldApi, "api_version")])
def test_conformance_catches_broken_controllers(plugin, message):
    with pytest.raises(AssertionError, match=message):
        check_controller(plugin)
