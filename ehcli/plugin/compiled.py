"""Compiled steps: a controller's per-sample work in numba, beside its numpy ``step``.

A controller's numpy :meth:`~ehcli.api.Controller.step` is called once per
sample from Python; for one case at 1 kHz, that call and the numpy calls in it
cost more than the compiled plant itself. A controller may also offer a
*compiled step* (:meth:`~ehcli.api.Controller.compiled`): a numba cfunc that
does the same for one case, which the loop then calls from compiled code for
every sample of every case, with the sensors, the estimator and the plant. It
must give the same numbers as ``step`` (``ehcli.testing.conformance.check_compiled_step``
compares them); a controller without one runs through ``step`` unchanged.

The kernel, of :func:`controller_kernel_signature`::

    kernel(t, inputs, params, state, out, estimate, friction_params)

- ``t`` [s]; ``inputs``: the sample's :data:`CONTROLLER_INPUTS`, in order;
- ``params``, ``state``: the case's row of :attr:`CompiledStep.params` and of
  :attr:`CompiledStep.state` (the kernel updates its state in place);
- ``out``: ``out[0]`` the command u [V], ``out[j]`` the signals
  (:attr:`CompiledStep.signals` says which slot is which);
- ``estimate``, ``friction_params``: the friction model's
  :attr:`~ehcli.api.FrictionModel.estimate_kernel` (an address, 0 when the
  model has none) and its kernel parameters, for
  ``friction_estimate(estimate, v, friction_params)`` inside the kernel.

Building blocks compiled the same way as the numpy ones of
:mod:`ehcli.plugin.filters` and :mod:`ehcli.plugin.blocks` (the same
arithmetic in the same order, so the same numbers): :func:`lowpass_step`,
:func:`differentiator_step`, :func:`desired_motion_step`, with
:func:`pack_lowpass` to lay a :class:`~ehcli.api.LowPass`'s coefficients
into a params row.

The numpy ``step`` of a controller whose law is its kernel calls
:meth:`ControllerKernel.each_case` (the kernel over every case of the
batch, from Python), so that the law is written once and both loops run
the same code.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ehcli.plugin.filters import LowPass
from ehcli.plugin.lazy_numba import LazyCFunc, LazyIntrinsic, lazy_njit

if TYPE_CHECKING:
    from numba.core.typing.templates import Signature

__all__ = [
    "CONTROLLER_INPUTS",
    "CompiledStep",
    "ControllerKernel",
    "DESIRED_MOTION_STATES",
    "DIFFERENTIATOR_STATES",
    "LOWPASS_COEFFICIENTS",
    "LOWPASS_STATES",
    "address_intrinsic",
    "controller_from_address",
    "controller_kernel",
    "controller_kernel_signature",
    "desired_motion_step",
    "differentiator_step",
    "friction_estimate",
    "friction_estimate_kernel",
    "friction_estimate_signature",
    "lowpass_step",
    "pack_lowpass",
]

#: What ``inputs[j]`` holds at each sample, j in this order: the measured
#: position [m], load pressure [Pa] and spool position [m]; the estimator's
#: x_hat [m], v_hat [m/s], a_hat [m/s^2], force_hat [N] (NaN without one);
#: ``has_estimator`` 1.0 when an estimator runs, else 0.0; the simulated true
#: velocity v_true [m/s]; the reference F_d [N] and its derivative dF_d [N/s].
CONTROLLER_INPUTS = (
    "x",
    "p_load",
    "x_spool",
    "x_hat",
    "v_hat",
    "a_hat",
    "force_hat",
    "has_estimator",
    "v_true",
    "F_d",
    "dF_d",
)

#: Floats of a low-pass in a params row (:func:`pack_lowpass`):
#: ``b0, b1, b2, a1, a2, zi1, zi2, passthrough``.
LOWPASS_COEFFICIENTS = 8
#: Floats of a low-pass's state: ``started, s1, s2``.
LOWPASS_STATES = 3
#: Floats of a differentiator's state: ``has_previous, previous``, then its low-pass's.
DIFFERENTIATOR_STATES = 2 + LOWPASS_STATES
#: Floats of a desired-motion integrator's state: ``started, x_d, x_d', x_d''``.
DESIRED_MOTION_STATES = 4


def controller_kernel_signature() -> Signature:
    """``void(float64 t, float64* inputs, float64* params, float64* state, float64* out,
    intp estimate, float64* friction_params)`` (built, and numba imported, when asked)."""
    from numba import types

    pointer = types.CPointer(types.float64)
    return types.void(types.float64, pointer, pointer, pointer, pointer, types.intp, pointer)


def friction_estimate_signature() -> Signature:
    """``float64(float64 v, float64* params)``: a friction model's estimate at one velocity."""
    from numba import types

    return types.float64(types.float64, types.CPointer(types.float64))


def address_intrinsic(signature: Callable[[], Signature]) -> Callable[[], Any]:
    """A factory of the intrinsic ``from_address(address)``: the cfunc at an address (an
    integer) as a callable of ``signature()``, for :class:`LazyIntrinsic`."""

    def factory() -> Any:
        from llvmlite import ir
        from numba import types
        from numba.core import cgutils
        from numba.extending import intrinsic

        function_type = types.FunctionType(signature())

        @intrinsic
        def from_address(typingctx: Any, address: Any) -> Any:
            def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
                function = cgutils.create_struct_proxy(function_type)(context, builder)
                voidptr = context.get_value_type(types.voidptr)
                function.c_addr = builder.inttoptr(args[0], voidptr)
                function.py_addr = ir.Constant(voidptr, None)
                function.jit_addr = ir.Constant(voidptr, None)
                return function._getvalue()

            return function_type(types.intp), codegen

        return from_address

    return factory


#: The compiled controller step at ``address`` (a cfunc of
#: :func:`controller_kernel_signature`) as a callable, inside numba code.
#:
#: A loop takes the kernel as a plain integer: numba then neither types nor
#: unboxes a function object on each call, and the loop compiles, and
#: caches, once for every controller.
controller_from_address = LazyIntrinsic(address_intrinsic(controller_kernel_signature))


@lazy_njit(cache=True)
def _each_case(
    address: int,
    t: float,
    inputs: Any,
    params: Any,
    state: Any,
    out: Any,
    estimate: int,
    friction_params: Any,
) -> None:
    """The kernel at ``address`` on row i of every array, for every case i."""
    kernel = controller_from_address(address)
    for i in range(inputs.shape[0]):
        kernel(
            t,
            inputs[i].ctypes,
            params[i].ctypes,
            state[i].ctypes,
            out[i].ctypes,
            estimate,
            friction_params[i].ctypes,
        )


class ControllerKernel(LazyCFunc):
    """A compiled controller step (:func:`controller_kernel`), also callable over a batch."""

    def each_case(
        self,
        t: float,
        inputs: np.ndarray,
        params: np.ndarray,
        state: np.ndarray,
        out: np.ndarray,
        estimate: int = 0,
        friction_params: np.ndarray | None = None,
    ) -> None:
        """Run the kernel once for every case, from Python: what a numpy ``step`` calls.

        Parameters
        ----------
        t : float
            Time [s].
        inputs : ndarray, shape (n, len(CONTROLLER_INPUTS))
            Each case's :data:`CONTROLLER_INPUTS`.
        params, state, out : ndarray, shape (n, P), (n, S), (n, O)
            C-contiguous float64; ``state`` and ``out`` are written in place.
        estimate : int
            A friction model's :attr:`~ehcli.api.FrictionModel.estimate_kernel`
            address; 0 (none) when the kernel does not call ``friction_estimate``.
        friction_params : ndarray, shape (n, q), optional
            The friction model's kernel parameters (default: none).
        """
        if friction_params is None:
            friction_params = np.zeros((inputs.shape[0], 1))
        _each_case(self.address, t, inputs, params, state, out, estimate, friction_params)


def controller_kernel(function: Callable[..., None]) -> ControllerKernel:
    """Make ``function`` a compiled controller step (a numba cfunc, cached, compiled on first use).

    Parameters
    ----------
    function : callable
        ``function(t, inputs, params, state, out, estimate, friction_params)``
        of :func:`controller_kernel_signature` (scalar numba code; the
        pointers index like arrays).

    Returns
    -------
    ControllerKernel
        For :attr:`CompiledStep.kernel`; its :meth:`~ControllerKernel.each_case`
        runs it over a batch from a numpy ``step``.
    """
    return ControllerKernel(function, controller_kernel_signature, cache=True)


def friction_estimate_kernel(function: Callable[[float, Any], float]) -> LazyCFunc:
    """Make ``function(v, params) -> F`` a friction model's compiled estimate.

    ``params`` is the model's row of :meth:`~ehcli.api.FrictionModel.kernel_params`;
    the result must equal :meth:`~ehcli.api.FrictionModel.estimate` at ``v`` [m/s].

    Returns
    -------
    ehcli.plugin.lazy_numba.LazyCFunc
        For :attr:`~ehcli.api.FrictionModel.estimate_kernel`.
    """
    return LazyCFunc(function, friction_estimate_signature, cache=True)


def _make_friction_estimate() -> Any:
    """``friction_estimate(estimate, v, friction_params)``: inside a controller kernel,
    the friction model's estimate [N] at velocity ``v`` [m/s], through the address
    ``estimate`` of its :func:`friction_estimate_kernel` (an intrinsic)."""
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def friction_estimate(typingctx: Any, address: Any, v: Any, params: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            double = ir.DoubleType()
            function_type = ir.FunctionType(double, [double, double.as_pointer()])
            function = builder.inttoptr(args[0], function_type.as_pointer())
            return builder.call(function, [args[1], args[2]])

        return types.float64(types.intp, types.float64, types.CPointer(types.float64)), codegen

    return friction_estimate


#: ``friction_estimate(estimate, v, friction_params)`` inside a controller
#: kernel: the friction model's estimate [N] at ``v`` [m/s], called through
#: the address the loop passes (never 0 when the controller's needs include
#: ``friction_estimate``: the loop then runs the numpy ``step`` instead).
friction_estimate = LazyIntrinsic(_make_friction_estimate)


@dataclass
class CompiledStep:
    """What :meth:`~ehcli.api.Controller.compiled` returns for a batch of n cases.

    Attributes
    ----------
    kernel : ControllerKernel
        From :func:`controller_kernel`.
    params : ndarray, shape (n, P)
        One row of constants per case.
    state : ndarray, shape (n, S)
        The initial state, one row per case (S may be 0); the loop updates it.
    signals : tuple of (str, int)
        The signals the numpy ``signals()`` returns, in its order, each with
        the ``out`` slot (>= 1) that holds it.
    """

    kernel: ControllerKernel
    params: np.ndarray
    state: np.ndarray
    signals: tuple[tuple[str, int], ...]

    @property
    def outputs(self) -> int:
        """Length of ``out``: the command and the highest signal slot."""
        return 1 + max((slot for _, slot in self.signals), default=0)


def pack_lowpass(lowpass: LowPass) -> np.ndarray:
    """A :class:`~ehcli.api.LowPass`'s coefficients as params columns, shape (n, 8).

    ``b0, b1, b2, a1, a2, zi1, zi2, passthrough`` (passthrough 1.0 where the
    case's cut-off is 0, i.e. no filtering), for :func:`lowpass_step`.
    """
    identity = (lowpass.b0 == 1.0) & (lowpass.b1 == 0.0) & (lowpass.b2 == 0.0)
    identity &= (lowpass.a1 == 0.0) & (lowpass.a2 == 0.0)
    passthrough = np.where(identity | lowpass.passthrough, 1.0, 0.0)
    columns = (lowpass.b0, lowpass.b1, lowpass.b2, lowpass.a1, lowpass.a2)
    return np.column_stack([*columns, lowpass._zi1, lowpass._zi2, passthrough])


@lazy_njit(cache=True, inline="always")
def lowpass_step(x: float, params: Any, at: int, state: Any, state_at: int) -> float:
    """One sample of :class:`~ehcli.api.LowPass` for one case (the same arithmetic).

    ``params[at:at + 8]`` from :func:`pack_lowpass`; ``state[state_at:state_at + 3]``
    (``started, s1, s2``, zeros to start). Returns the filtered sample.
    """
    if params[at + 7] != 0.0:
        return x
    if state[state_at] == 0.0:  # the first sample: start at the steady state of x
        state[state_at] = 1.0
        state[state_at + 1] = params[at + 5] * x
        state[state_at + 2] = params[at + 6] * x
    s1, s2 = state[state_at + 1], state[state_at + 2]
    b0, b1, b2, a1, a2 = params[at], params[at + 1], params[at + 2], params[at + 3], params[at + 4]
    # y = b0 x + s1,  s1 = b1 x - a1 y + s2,  s2 = b2 x - a2 y
    y = b0 * x + s1
    state[state_at + 1] = b1 * x - a1 * y + s2
    state[state_at + 2] = b2 * x - a2 * y
    return y


@lazy_njit(cache=True, inline="always")
def differentiator_step(
    x: float, rate: float, params: Any, at: int, state: Any, state_at: int
) -> float:
    """One sample of :class:`~ehcli.api.Differentiator`: ``LPF((x_k - x_{k-1}) rate)``.

    ``rate`` [Hz]; the low-pass at ``params[at:]``; ``state[state_at:state_at + 5]``
    (zeros to start). The first sample's derivative is zero.
    """
    if state[state_at] == 0.0:
        state[state_at] = 1.0
        state[state_at + 1] = x
    difference = (x - state[state_at + 1]) * rate
    state[state_at + 1] = x
    return lowpass_step(difference, params, at, state, state_at + 2)


@lazy_njit(cache=True, inline="always")
def _desired_acceleration(x: float, v: float, force: float, m: float, k: float, b: float) -> float:
    return (force - k * x - b * v) / m


@lazy_njit(cache=True, inline="always")
def desired_motion_step(
    F_d: float, dF_d: float, m: float, k: float, b: float, h: float, state: Any, state_at: int
) -> float:
    """One sample of :class:`~ehcli.api.DesiredMotion`: x_d' [m/s] now, then advance by RK4.

    ``m x_d'' + b x_d' + k x_d = F_d`` over the period ``h`` [s];
    ``state[state_at:state_at + 4]`` (zeros to start) holds ``started, x_d,
    x_d'`` and, after the call, this sample's ``x_d''`` [m/s^2].
    """
    if state[state_at] == 0.0:  # the first sample: at rest, in equilibrium with F_d
        state[state_at] = 1.0
        state[state_at + 1] = F_d / k if k > 0.0 else 0.0
        state[state_at + 2] = 0.0
    x, v = state[state_at + 1], state[state_at + 2]
    f_mid, f_end = F_d + 0.5 * h * dF_d, F_d + h * dF_d
    a1 = _desired_acceleration(x, v, F_d, m, k, b)
    a2 = _desired_acceleration(x + 0.5 * h * v, v + 0.5 * h * a1, f_mid, m, k, b)
    a3 = _desired_acceleration(x + 0.5 * h * (v + 0.5 * h * a1), v + 0.5 * h * a2, f_mid, m, k, b)
    a4 = _desired_acceleration(x + h * (v + 0.5 * h * a2), v + h * a3, f_end, m, k, b)
    state[state_at + 1] = x + h * v + h * h / 6.0 * (a1 + a2 + a3)
    state[state_at + 2] = v + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    state[state_at + 3] = a1
    return v
