"""ehcli.testing's conformance suite over every built-in plugin, and against broken ones."""

import re
import warnings

import numpy as np
import pytest

from ehcli.plugin.contracts import Controller, FrictionModel, PluginParams, Signal
from ehcli.plugin.registry import discover
from ehcli.testing import check_controller, check_friction_model
from ehcli.testing.conformance import smoke_controller, smoke_friction_model

BUILTIN = [info for info in discover() if info.distribution == "ehcli-builtin"]
CONTROLLERS = [i for i in BUILTIN if i.kind == "controller"]
FRICTION = [i for i in BUILTIN if i.kind == "friction"]
CORE = [info for info in discover() if info.distribution == "ehcli"]


@pytest.mark.parametrize("info", CONTROLLERS, ids=[i.name for i in CONTROLLERS])
def test_builtin_controllers_conform(info):
    check_controller(info.cls)


@pytest.mark.parametrize("info", FRICTION, ids=[i.name for i in FRICTION])
def test_builtin_friction_models_conform(info):
    check_friction_model(info.cls)


@pytest.mark.parametrize("info", CORE, ids=[i.name for i in CORE])
def test_core_plugins_conform(info):
    (check_controller if info.kind == "controller" else check_friction_model)(info.cls)


class MixesCases(Controller):
    """Uses the batch mean: its batched result differs from a per-case loop."""

    api_version = "2.0"

    class Params(PluginParams):
        gain: float = 1e-6

    def step(self, t, meas, ref):
        return np.full(self.n, np.mean(meas.p_load) * self.params.gain[0])


class WrongShape(Controller):
    api_version = "2.0"

    def step(self, t, meas, ref):
        return np.zeros(self.n + 1)


class Mutates(Controller):
    api_version = "2.0"

    def step(self, t, meas, ref):
        meas.x *= 2.0
        return np.zeros(self.n)


class LaxParams(Controller):
    api_version = "2.0"

    class Params(PluginParams):
        model_config = {"extra": "allow"}

    def step(self, t, meas, ref):
        return np.zeros(self.n)


class OldApi(Controller):
    api_version = "0.3"

    def step(self, t, meas, ref):
        return np.zeros(self.n)


class NoApi(Controller):
    def step(self, t, meas, ref):
        return np.zeros(self.n)


class NoStep(Controller):
    api_version = "2.0"


class NonFinite(Controller):
    api_version = "2.0"

    def step(self, t, meas, ref):
        return np.full(self.n, np.nan)


class Undeclared(Controller):
    """Declares one signal and returns another."""

    api_version = "2.0"
    SIGNALS = {"e": Signal("N")}

    def step(self, t, meas, ref):
        return np.zeros(self.n)

    def signals(self):
        return {"e": np.zeros(self.n), "other": np.zeros(self.n)}


class UnknownNeed(Controller):
    api_version = "2.0"

    class Params(PluginParams):
        oracle: bool = True

    @classmethod
    def needs(cls, params):
        return {"a_crystal_ball": "oracle"}

    def step(self, t, meas, ref):
        return np.zeros(self.n)


class NeedsASet(UnknownNeed):
    @classmethod
    def needs(cls, params):
        return frozenset({"estimator"})


class NeedsAStranger(UnknownNeed):
    @classmethod
    def needs(cls, params):
        return {"estimator": "velocity"}


class BadContextAnswer(Controller):
    api_version = "2.0"

    @classmethod
    def check_context(cls, params, context):
        return ["velocity_cutoff too high"]

    def step(self, t, meas, ref):
        return np.zeros(self.n)


@pytest.mark.parametrize(
    "plugin, message",
    [
        (MixesCases, "mixes cases"),
        (WrongShape, "returned shape"),
        (Mutates, "changed its inputs"),
        (LaxParams, "accepts an unknown key"),
        (OldApi, "api_version"),
        (NoApi, "no api_version"),
        (NoStep, "does not override step"),
        (NonFinite, "non-finite"),
        (Undeclared, "other, not declared in SIGNALS"),
        (UnknownNeed, "a_crystal_ball"),
        (NeedsASet, "must return a dict"),
        (NeedsAStranger, "'velocity' .* not a key of Params"),
        (BadContextAnswer, "check_context"),
    ],
)
def test_conformance_catches_broken_controllers(plugin, message):
    with pytest.raises(AssertionError, match=message):
        check_controller(plugin)


class Quiet(Controller):
    """Returns a signal it does not declare: allowed, with a warning."""

    api_version = "2.0"

    def step(self, t, meas, ref):
        return np.zeros(self.n)

    def signals(self):
        return {"e": np.zeros(self.n)}


def test_undeclared_signals_without_any_declared_warn():
    with pytest.warns(UserWarning, match="SIGNALS declares none"):
        check_controller(Quiet)


def test_declared_signals_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_controller(next(i.cls for i in CONTROLLERS if i.name == "alleyne-c2"))


class BadKernelParams(FrictionModel):
    api_version = "2.0"
    kernel = next(i.cls for i in CORE if i.name == "none").kernel

    def kernel_params(self):
        return np.zeros(self.n)

    def estimate(self, v):
        return np.zeros(np.shape(v))


class NanEstimate(BadKernelParams):
    def kernel_params(self):
        return np.zeros((self.n, 1))

    def estimate(self, v):
        return np.full(np.shape(v), np.nan)


class WrongStates(NanEstimate):
    def estimate(self, v):
        return np.zeros(np.shape(v))

    def initial_states(self):
        return np.zeros((self.n, 2))


@pytest.mark.parametrize(
    "plugin, message",
    [
        (BadKernelParams, r"kernel_params\(\) has shape \(\d,\)"),
        (NanEstimate, "finite forces"),
        (WrongStates, r"initial_states\(\) has shape \(\d, 2\)"),
    ],
)
def test_friction_smoke_step_catches(plugin, message):
    # the loader's smoke step (two cases) and the suite (n = 1 first) say the same
    with pytest.raises(AssertionError, match=message):
        smoke_friction_model(plugin, plugin.Params())
    with pytest.raises(AssertionError, match=message):
        check_friction_model(plugin)


def test_smoke_step_passes_every_installed_plugin():
    for info in discover():
        if info.cls is not None and info.note is None:
            smoke = smoke_controller if info.kind == "controller" else smoke_friction_model
            smoke(info.cls, info.cls.Params())


class ReadsTheEstimator(Controller):
    """Feeds back the estimator's velocity whatever its parameters, and says no need."""

    api_version = "2.0"

    def step(self, t, meas, ref):
        return -1e-3 * meas.v_hat


class ReadsTheTrueState(Controller):
    api_version = "2.0"

    def step(self, t, meas, ref):
        return -1e-3 * meas.v_true


class DeclaresTheEstimator(ReadsTheEstimator):
    class Params(PluginParams):
        velocity: str = "kalman"

    @classmethod
    def needs(cls, params):
        return {"estimator": "velocity"}


@pytest.mark.parametrize(
    "plugin, need, without",
    [
        (ReadsTheEstimator, "estimator", '[estimator] model = "none"'),
        (ReadsTheTrueState, "true_state", "a replay"),
    ],
)
def test_an_undeclared_need_fails_the_suite(plugin, need, without):
    """Each need an experiment can lack is taken away in one short case: if the
    controller then fails, needs() must have said so, for validate to refuse it."""
    with pytest.raises(AssertionError, match=f"with {re.escape(without)}.*not declare '{need}'"):
        check_controller(plugin)


def test_a_declared_need_passes_and_is_refused_by_validate():
    check_controller(DeclaresTheEstimator)
    with pytest.raises(ValueError, match="needs the estimator"):
        check_controller(DeclaresTheEstimator, estimator="none")


@pytest.mark.parametrize("info", CONTROLLERS, ids=[i.name for i in CONTROLLERS])
def test_builtin_controllers_conform_without_an_estimator(info):
    check_controller(info.cls, estimator="none")
