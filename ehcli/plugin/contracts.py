"""The plugin contracts: controllers and friction models, on arrays of cases.

A plugin is a class registered under an entry point, group
``ehcli.controllers`` or ``ehcli.friction``; the entry point's name is the
name used in experiment files. Every array a plugin sees or returns has shape
``(n,)``, one element per case of the batch being run.

Parameters come from the ``[controller]`` or ``[friction]`` table (less its
``model`` key), validated by the plugin's ``Params`` (a pydantic model whose
unknown keys are errors), then stacked over the batch by :func:`stack_params`:
a float field becomes an array of shape ``(n,)``; any other field (int, str,
bool) is the same for every case of a batch and stays a scalar.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict

from ehcli.plugin.lazy_numba import LazyCFunc
from ehcli.plugin.plant_params import PlantParams

if TYPE_CHECKING:
    from numba.core.typing.templates import Signature

    from ehcli.plugin.compiled import CompiledStep

__all__ = [
    "FRICTION_KERNEL_SIGNATURE",  # noqa: F822 (module __getattr__: built when asked)
    "NEEDS",
    "Controller",
    "ExperimentContext",
    "FrictionModel",
    "Measurement",
    "PluginParams",
    "ReferenceSample",
    "Signal",
    "friction_kernel",
    "friction_kernel_signature",
    "stack_params",
]

#: What a controller may need beyond the measured x, p_load and x_spool, for
#: :meth:`Controller.needs`: name -> what it is.
NEEDS: dict[str, str] = {
    "estimator": "the estimator's x_hat, v_hat, a_hat and force_hat ([estimator] model not none)",
    "true_state": "the simulated true velocity v_true (a simulation, not a replay)",
    "friction_estimate": "the friction model's estimate(v), for feedforward",
}


@dataclass(frozen=True)
class Signal:
    """How a recorded signal is shown: its unit, the plot axis it shares, its symbol.

    Parameters
    ----------
    unit : str
        SI unit, e.g. ``"s"`` or ``"N"`` ("" for a pure number).
    group : str
        Signals of one group share an axis in ``ehcli plot`` (default: the
        signal's own axis).
    label : str
        Symbol for axes and legends, e.g. ``"K̂a+"`` (default: the name).
    """

    unit: str = ""
    group: str = ""
    label: str = ""


@dataclass(frozen=True)
class ExperimentContext:
    """What a plugin may check its parameters against, at ``ehcli validate``.

    Attributes
    ----------
    sample_rate : float
        Controller rate [Hz]; a filter cut-off must stay below half of it.
    duration : float
        Run length [s] (a replay: the recording's).
    source : {"simulation", "replay"}
        Whether the plant is simulated or a recording is replayed.
    plant : dict of str to float
        The plant's parameters by name (SI), as resolved for the case.
    estimator : str
        The ``[estimator]`` model (``"none"`` when off).
    friction : str
        The ``[friction]`` model's name.
    """

    sample_rate: float
    duration: float
    source: str
    plant: dict[str, float]
    estimator: str
    friction: str

    @property
    def nyquist(self) -> float:
        """Half the sample rate [Hz]."""
        return self.sample_rate / 2.0

    def cutoffs_below_nyquist(self, params: BaseModel, *names: str) -> dict[str, str]:
        """Problems of the cut-off keys ``names`` [Hz] of ``params`` at or above Nyquist.

        For a plugin's :meth:`Controller.check_context`; a cut-off of 0 (no
        filter) passes.
        """
        problems: dict[str, str] = {}
        for name in names:
            value = getattr(params, name)
            if value >= self.nyquist:
                problems[name] = (
                    f"must be below the Nyquist frequency, {self.nyquist:g} Hz at "
                    f"sample_rate {self.sample_rate:g} Hz (got {value!r})"
                )
        return problems


#: Signature of a friction model's compiled force kernel:
#: ``kernel(v, f_other, z, params, out)`` with ``v`` the velocity [m/s],
#: ``f_other`` the sum of the other forces on the mass [N], ``z`` a pointer to
#: the model's own states, ``params`` a pointer to its kernel parameters
#: (one row of :meth:`FrictionModel.kernel_params`), and ``out`` a pointer
#: that receives ``out[0]`` the friction force [N] (opposing motion, so the
#: mass feels ``f_other - out[0]``), ``out[1]`` 1.0 in a stick mode (velocity
#: held at zero) else 0.0, and ``out[2 + j]`` the derivative of ``z[j]``.
#: (A numba signature, built on first use: importing this module imports no numba.)
def friction_kernel_signature() -> Signature:
    """:data:`FRICTION_KERNEL_SIGNATURE`, built (and numba imported) when first asked."""
    from numba import types

    return types.void(
        types.float64,
        types.float64,
        types.CPointer(types.float64),
        types.CPointer(types.float64),
        types.CPointer(types.float64),
    )


def __getattr__(name: str) -> Any:
    # FRICTION_KERNEL_SIGNATURE is a numba type: built when asked (PEP 562)
    if name == "FRICTION_KERNEL_SIGNATURE":
        return friction_kernel_signature()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def friction_kernel(
    function: Callable[[float, float, np.ndarray, np.ndarray, np.ndarray], None],
) -> LazyCFunc:
    """Make ``function`` a friction kernel (a numba cfunc, cached, compiled on first use).

    Use as a decorator on a module-level function of signature
    :data:`FRICTION_KERNEL_SIGNATURE`. The plant's RK4 loop calls it through
    a function pointer, so it is compiled once whatever the model.

    Parameters
    ----------
    function : callable
        ``function(v, f_other, z, params, out) -> None``: two floats, then
        ``z``, ``params`` and ``out``, which the kernel indexes like arrays
        (in the compiled loop they are pointers to float64).

    Returns
    -------
    ehcli.plugin.lazy_numba.LazyCFunc
        The kernel, for :attr:`FrictionModel.kernel`: numba compiles it (or
        loads it from its cache) when the plant first takes its ``address``,
        so that importing a plugin imports no numba.
    """
    return LazyCFunc(function, friction_kernel_signature, cache=True)


class PluginParams(BaseModel):
    """Base for plugin ``Params``: unknown keys are errors, values are checked."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


def stack_params(cases: Sequence[BaseModel]) -> SimpleNamespace:
    """Stack one validated ``Params`` per case into a batch.

    Float fields become arrays of shape ``(n,)``; other fields must be equal
    across the batch (the runner groups cases so) and are kept as scalars.

    Parameters
    ----------
    cases : sequence of pydantic.BaseModel
        One validated ``Params`` per case, all of one model (at least one).

    Returns
    -------
    SimpleNamespace
        The fields by name: arrays of shape ``(n,)`` or scalars.
    """
    first = cases[0]
    stacked: dict[str, Any] = {}
    for name in type(first).model_fields:
        values = [getattr(case, name) for case in cases]
        if isinstance(values[0], float):
            stacked[name] = np.array(values, dtype=np.float64)
        else:
            if any(value != values[0] for value in values[1:]):
                raise ValueError(f"parameter {name!r} differs within a batch")
            stacked[name] = values[0]
    return SimpleNamespace(**stacked)


@dataclass
class Measurement:
    """What the rig's sensors give at one sample, for a batch of cases.

    All arrays have shape ``(n,)``, SI units. A simulation and a replay fill
    the same fields, so a controller cannot tell them apart; ``v_true`` is
    the simulated true velocity (None in a replay), for analysis only. The
    ``*_hat`` fields are the causal estimator's (``[estimator]``), None when
    it is off.
    """

    t: float  #: time [s]
    x: np.ndarray  #: piston position [m]
    p_load: np.ndarray  #: load pressure P1 - P2 [Pa]
    x_spool: np.ndarray  #: spool position [m]
    v_true: np.ndarray | None = None  #: true velocity [m/s], simulation only
    x_hat: np.ndarray | None = None  #: estimated position [m] (None: no estimator)
    v_hat: np.ndarray | None = None  #: estimated velocity [m/s]
    a_hat: np.ndarray | None = None  #: estimated acceleration [m/s^2]
    force_hat: np.ndarray | None = None  #: m a_hat + k x_hat + b v_hat [N]


@dataclass
class ReferenceSample:
    """Desired force at one sample: ``F_d`` [N] and its time derivative [N/s]."""

    F_d: np.ndarray
    dF_d: np.ndarray


class Controller:
    """Base of a controller plugin (entry-point group ``ehcli.controllers``).

    Lifecycle: constructed once per batch, before the first sample (the
    constructor stores its arguments and calls :meth:`setup`, where a plugin
    builds its filters and initial estimates); then :meth:`step` once per
    sample, followed by :meth:`signals`; nothing is called at the end of a run.

    Parameters
    ----------
    params : SimpleNamespace
        The ``[controller]`` table stacked over the batch (:func:`stack_params`).
    plant : PlantParams
        The plant model the controller may use (the true one in simulation).
    friction : FrictionModel
        The friction model of the experiment, for feedforward (eq. 23).
    n : int
        Number of cases.
    dt : float
        Controller period [s].
    """

    #: pydantic model of the ``[controller]`` table, less ``model``.
    Params: ClassVar[type[BaseModel]] = PluginParams
    #: The plugin API version the plugin is written for, e.g. ``"2.0"``. Every
    #: plugin declares it (there is no default): the loader refuses another major.
    api_version: ClassVar[str]
    #: The names :meth:`signals` returns, each with its unit, plot group and
    #: symbol; they are recorded as ``ctrl.<name>``.
    SIGNALS: ClassVar[dict[str, Signal]] = {}

    def __init__(
        self,
        params: SimpleNamespace,
        plant: PlantParams,
        friction: FrictionModel,
        n: int,
        dt: float,
    ) -> None:
        self.params = params
        self.plant = plant
        self.friction = friction
        self.n = n
        self.dt = dt
        self.setup()

    def setup(self) -> None:
        """Build the controller's state for the batch (filters, initial estimates).

        Called once by the constructor, with ``params``, ``plant``,
        ``friction``, ``n`` and ``dt`` already set as attributes; override it
        (calling ``super().setup()``) rather than ``__init__``.
        """

    def step(self, t: float, meas: Measurement, ref: ReferenceSample) -> np.ndarray:
        """Return the valve command u [V], shape ``(n,)``, for this sample."""
        raise NotImplementedError

    def signals(self) -> dict[str, np.ndarray]:
        """Internal signals to record as ``ctrl.<name>``, each shape ``(n,)``.

        Declare each name in :attr:`SIGNALS` for its unit and plot axis.
        """
        return {}

    def compiled(self) -> CompiledStep | None:
        """The same controller as a compiled step for this batch, or None (the default).

        Optional, for speed: a :class:`~ehcli.api.CompiledStep` whose kernel
        does what :meth:`step` and :meth:`signals` do, for one case, giving
        the same numbers (see :mod:`ehcli.plugin.compiled`). Called after
        :meth:`setup`, before the first sample; returning None (say, for a
        setting the kernel does not cover) runs :meth:`step` as usual.
        """
        return None

    @classmethod
    def needs(cls, params: BaseModel) -> dict[str, str]:
        """What the controller reads beyond x, p_load and x_spool: need -> the key asking.

        Needs are keys of :data:`NEEDS`; the value names the parameter that
        makes the controller need it, for the message (e.g. ``{"estimator":
        "velocity"}``). Called once per case with its validated ``Params``;
        ``ehcli validate`` refuses an experiment that cannot provide one (the
        estimator with ``[estimator] model = "none"``, the true state in a
        replay).
        """
        return {}

    @classmethod
    def check_context(cls, params: BaseModel, context: ExperimentContext) -> dict[str, str]:
        """Problems of ``params`` in this experiment: key -> message (empty: none).

        For what the ``Params`` model cannot see alone, such as a cut-off
        at or above ``context.nyquist``. ``ehcli validate`` exits 2 with the key.
        """
        return {}


class FrictionModel:
    """Base of a friction model plugin (entry-point group ``ehcli.friction``).

    The plant integrates the model through its compiled :attr:`kernel`;
    controllers use :meth:`estimate` for feedforward.

    Parameters
    ----------
    params : SimpleNamespace
        The ``[friction]`` table stacked over the batch (:func:`stack_params`).
    n : int
        Number of cases.
    """

    Params: ClassVar[type[BaseModel]] = PluginParams
    #: The plugin API version the plugin is written for (no default; see Controller).
    api_version: ClassVar[str]
    #: Names of the ``Params`` fields the kernel reads, in the order of its
    #: ``params`` pointer (``params[0]`` is the first); :meth:`kernel_params`
    #: stacks them.
    KERNEL_PARAMS: ClassVar[tuple[str, ...]] = ()
    #: Compiled force kernel (see :func:`friction_kernel`).
    kernel: ClassVar[Any] = None
    #: Optional compiled :meth:`estimate` at one velocity, reading a row of
    #: :meth:`kernel_params` (see :func:`~ehcli.api.friction_estimate_kernel`):
    #: what a controller's compiled step calls for friction feedforward.
    estimate_kernel: ClassVar[Any] = None
    #: Number of internal states the plant integrates with its own (LuGre's z).
    n_states: ClassVar[int] = 0
    #: The internal states by name, in order (``n_states`` of them), with their
    #: units; the loop records them as ``friction.<name>``.
    STATES: ClassVar[dict[str, Signal]] = {}

    def __init__(self, params: SimpleNamespace, n: int) -> None:
        self.params = params
        self.n = n

    def kernel_params(self) -> np.ndarray:
        """Kernel parameters, shape ``(n, q)``, one row per case.

        By default the fields named in :attr:`KERNEL_PARAMS`, as columns
        (one column of zeros when there are none).
        """
        if not self.KERNEL_PARAMS:
            return np.zeros((self.n, 1))
        return np.column_stack(
            [
                np.broadcast_to(np.asarray(getattr(self.params, name), dtype=float), (self.n,))
                for name in self.KERNEL_PARAMS
            ]
        )

    def initial_states(self) -> np.ndarray:
        """Initial internal states, shape ``(n, n_states)``."""
        return np.zeros((self.n, self.n_states))

    def stick_band(self) -> np.ndarray:
        """Speed [m/s] below which the kernel may report "stick", shape ``(n,)``.

        After each substep the plant asks the kernel again, and holds the
        velocity at zero where it says "stick", only while |v| is below this
        band; 0 (the default) means the model has no stick mode.
        """
        return np.zeros(self.n)

    def estimate(self, v: np.ndarray) -> np.ndarray:
        """Friction force [N] expected at velocity ``v`` [m/s], for feedforward.

        ``v`` has shape ``(n,)`` (one per case) or ``(samples, n)``; the result
        has its shape. ``ehcli identify friction`` fits the model's parameters
        through this method.
        """
        return np.zeros(np.shape(v))

    @classmethod
    def check_context(cls, params: BaseModel, context: ExperimentContext) -> dict[str, str]:
        """Problems of ``params`` in this experiment: key -> message (see Controller)."""
        return {}
