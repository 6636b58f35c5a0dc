"""Pieces of friction laws that several models share, compiled for kernels.

- :func:`karnopp_stick`: Karnopp's (1985) stick band. Inside ``|v| < v_stick``
  the velocity counts as zero: while the other forces stay within the
  breakaway force the mass sticks (friction balances them and the plant holds
  the velocity at zero); once they exceed it, the mass breaks away in their
  direction against the breakaway force. Outside the band the model's own
  slip law applies.
- :func:`stribeck_magnitude`: the exponential Stribeck curve
  ``Fc + (Fs - Fc) exp(-(v / v_s)^2)`` (Armstrong-Hélouvry et al. 1994).
- :class:`StickSlipFriction`: the base of a model with a ``v_stick`` parameter.

All are numba functions, compiled on first use (importing a plugin imports
no numba): callable from a kernel (scalars) and from Python (scalars or
arrays, for a model's ``estimate``).
"""

import numpy as np
from pydantic import Field

from ehcli.plugin.contracts import FrictionModel, PluginParams
from ehcli.plugin.lazy_numba import lazy_njit

__all__ = ["StickBandParams", "StickSlipFriction", "karnopp_stick", "stribeck_magnitude"]


@lazy_njit(cache=True, inline="always")
def karnopp_stick(
    v: float, f_other: float, breakaway: float, v_stick: float, out: np.ndarray
) -> bool:
    """Apply the stick band; True when it decided ``out[0]`` and ``out[1]``.

    Parameters
    ----------
    v : float
        Velocity [m/s].
    f_other : float
        Sum of the other forces on the mass [N].
    breakaway : float
        Largest friction force while stuck [N].
    v_stick : float
        Half-width of the stick band [m/s].
    out : ndarray
        The kernel's output (in a kernel, its ``out`` pointer to float64):
        ``out[0]`` friction [N], ``out[1]`` stick flag.

    Returns
    -------
    bool
        True when ``|v| < v_stick`` (the band decided), False to apply the slip law.
    """
    if abs(v) >= v_stick:
        return False
    if abs(f_other) <= breakaway:
        out[0] = f_other
        out[1] = 1.0
    else:
        out[0] = breakaway if f_other > 0.0 else -breakaway
        out[1] = 0.0
    return True


@lazy_njit(cache=True)
def stribeck_magnitude(
    v: float | np.ndarray,
    Fs: float | np.ndarray,
    Fc: float | np.ndarray,
    v_s: float | np.ndarray,
) -> float | np.ndarray:
    """Magnitude of the exponential Stribeck curve [N].

    ``g(v) = Fc + (Fs - Fc) exp(-(v / v_s)^2)``: ``Fs`` at rest, falling to
    ``Fc`` over a few ``v_s``.

    Parameters
    ----------
    v : float or ndarray, shape (n,)
        Velocity [m/s].
    Fs, Fc : float or ndarray, shape (n,)
        Breakaway and Coulomb forces [N].
    v_s : float or ndarray, shape (n,)
        Stribeck velocity [m/s], > 0.

    Returns
    -------
    float or ndarray, shape (n,)
        ``g(v)`` [N].
    """
    ratio = v / v_s
    return Fc + (Fs - Fc) * np.exp(-ratio * ratio)


class StickBandParams(PluginParams):
    """``v_stick``: the half-width of Karnopp's stick band, for :class:`StickSlipFriction`."""

    v_stick: float = Field(default=1.0e-3, gt=0.0, description="stick band, m/s")


class StickSlipFriction(FrictionModel):
    """Base of a friction model whose ``Params`` has ``v_stick`` [m/s] (:class:`StickBandParams`).

    Its kernel applies :func:`karnopp_stick` with that band, so the plant
    may hold the velocity at zero while ``|v| < v_stick``.
    """

    def stick_band(self) -> np.ndarray:
        """``v_stick`` per case [m/s], shape ``(n,)``."""
        return np.broadcast_to(self.params.v_stick, (self.n,)).astype(float)
