"""The plugin API: everything a controller or friction model plugin imports.

Plugin authors import from this module only; the rest of the package is
private and may change without notice. ``API_VERSION`` is the contract's
version (CHANGELOG.md, section "Plugin API"); a plugin declares the version
it is written for as ``api_version`` on its class.

Contracts
    :class:`Controller`, :class:`FrictionModel`, :class:`PluginParams`,
    :class:`Measurement`, :class:`ReferenceSample`, :func:`stack_params`,
    :class:`Signal` (units and plot groups of recorded signals),
    :class:`ExperimentContext` and :data:`NEEDS` (what a plugin checks against).
Friction kernels
    :func:`friction_kernel`, :data:`FRICTION_KERNEL_SIGNATURE`,
    :func:`karnopp_stick`, :func:`stribeck_magnitude`,
    :class:`StickSlipFriction` with :class:`StickBandParams`.
Control blocks and filters
    :class:`VelocitySource`, :class:`SwitchedEstimate`, :class:`DesiredMotion`,
    :class:`FilteredForceEstimate`, :class:`FrictionMagnitudeEstimate`,
    :class:`ButterworthDerivatives`, :class:`LowPass`, :class:`Differentiator`,
    :func:`force_from_motion`.
Compiled steps (optional, for speed: :mod:`ehcli.plugin.compiled`)
    :class:`CompiledStep`, :func:`controller_kernel`, :data:`CONTROLLER_INPUTS`,
    :func:`friction_estimate_kernel`, :data:`friction_estimate`,
    :func:`lowpass_step`, :func:`differentiator_step`, :func:`desired_motion_step`,
    :func:`pack_lowpass`, :data:`LOWPASS_COEFFICIENTS`, :data:`LOWPASS_STATES`,
    :data:`DIFFERENTIATOR_STATES`, :data:`DESIRED_MOTION_STATES`,
    :func:`check_compiled_step`.
Waveforms
    :class:`WaveformParams`, :func:`evaluate_waveform`.
The plant a controller is given
    :class:`PlantParams`, :data:`PLANT_PARAMETERS`, :data:`PRESETS`,
    :func:`equilibrium_state`.
Conformance suite (for a plugin's tests)
    :func:`check_controller`, :func:`check_friction_model`, :func:`nominal_inputs`.
Plugins by name (for a plugin's tests)
    :func:`registered_plugins` (classes under names for the duration, without
    installing them), :func:`load_plugin` (an installed or registered class).
"""

from ehcli import API_VERSION
from ehcli.plugin.blocks import (
    VELOCITY_SOURCES,
    DesiredMotion,
    FilteredForceEstimate,
    FrictionMagnitudeEstimate,
    SwitchedEstimate,
    VelocityName,
    VelocitySource,
)
from ehcli.plugin.compiled import (
    CONTROLLER_INPUTS,
    DESIRED_MOTION_STATES,
    DIFFERENTIATOR_STATES,
    LOWPASS_COEFFICIENTS,
    LOWPASS_STATES,
    CompiledStep,
    controller_kernel,
    desired_motion_step,
    differentiator_step,
    friction_estimate,
    friction_estimate_kernel,
    lowpass_step,
    pack_lowpass,
)
from ehcli.plugin.contracts import (
    NEEDS,
    Controller,
    ExperimentContext,
    FrictionModel,
    Measurement,
    PluginParams,
    ReferenceSample,
    Signal,
    friction_kernel,
    stack_params,
)
from ehcli.plugin.contracts import friction_kernel_signature as _friction_kernel_signature
from ehcli.plugin.filters import ButterworthDerivatives, Differentiator, LowPass
from ehcli.plugin.friction_laws import (
    StickBandParams,
    StickSlipFriction,
    karnopp_stick,
    stribeck_magnitude,
)
from ehcli.plugin.motion import force_from_motion
from ehcli.plugin.plant_params import PLANT_PARAMETERS, PRESETS, PlantParams, equilibrium_state
from ehcli.plugin.registry import load_plugin, registered_plugins
from ehcli.plugin.waveforms import WaveformParams, evaluate_waveform
from ehcli.testing.conformance import (
    check_compiled_step,
    check_controller,
    check_friction_model,
    nominal_inputs,
)

__all__ = [
    "API_VERSION",
    "CONTROLLER_INPUTS",
    "DESIRED_MOTION_STATES",
    "DIFFERENTIATOR_STATES",
    "LOWPASS_COEFFICIENTS",
    "LOWPASS_STATES",
    "CompiledStep",
    "check_compiled_step",
    "controller_kernel",
    "desired_motion_step",
    "differentiator_step",
    "friction_estimate",
    "friction_estimate_kernel",
    "lowpass_step",
    "pack_lowpass",
    "FRICTION_KERNEL_SIGNATURE",  # noqa: F822 (module __getattr__: built when asked)
    "NEEDS",
    "PLANT_PARAMETERS",
    "PRESETS",
    "VELOCITY_SOURCES",
    "ButterworthDerivatives",
    "Controller",
    "DesiredMotion",
    "ExperimentContext",
    "Differentiator",
    "FilteredForceEstimate",
    "FrictionMagnitudeEstimate",
    "FrictionModel",
    "LowPass",
    "Measurement",
    "PlantParams",
    "PluginParams",
    "ReferenceSample",
    "Signal",
    "StickBandParams",
    "StickSlipFriction",
    "SwitchedEstimate",
    "VelocityName",
    "VelocitySource",
    "WaveformParams",
    "check_controller",
    "check_friction_model",
    "equilibrium_state",
    "evaluate_waveform",
    "force_from_motion",
    "friction_kernel",
    "karnopp_stick",
    "load_plugin",
    "nominal_inputs",
    "registered_plugins",
    "stack_params",
    "stribeck_magnitude",
]


#: Names of __all__ that :func:`__getattr__` builds when asked.
_LAZY_NAMES = ("FRICTION_KERNEL_SIGNATURE",)


def __getattr__(name: str) -> object:
    # FRICTION_KERNEL_SIGNATURE is a numba type, built when asked: importing
    # ehcli.api (every plugin does) imports no numba (PEP 562)
    if name == "FRICTION_KERNEL_SIGNATURE":
        return _friction_kernel_signature()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
