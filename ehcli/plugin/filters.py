"""Causal filters run sample by sample over arrays of cases.

The paper's rig (section 4) passes the pressure measurement through a
second-order 70 Hz Butterworth low-pass and differentiates numerically
through the same filter. These classes do that for a batch of cases, one
call per sample; the coefficients are :func:`scipy.signal.butter`'s, in
closed form (:func:`butterworth2`: scipy.signal takes a second to import).
"""

from __future__ import annotations

import numpy as np

__all__ = ["ButterworthDerivatives", "Differentiator", "LowPass", "butterworth2"]


def butterworth2(cutoff: float, sample_rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Second-order Butterworth low-pass, digital: ``b, a`` as ``scipy.signal.butter(2, ...)``.

    The bilinear transform with the cut-off pre-warped, ``K = tan(pi f_c / f_s)``::

        b = K^2 [1, 2, 1] / D,   a = [1, 2 (K^2 - 1) / D, (1 - sqrt2 K + K^2) / D],
        D = 1 + sqrt2 K + K^2

    equal to scipy's to a few units in the last place (tests/test_filters_metrics.py).

    Parameters
    ----------
    cutoff : float
        Cut-off frequency [Hz], in ``(0, sample_rate / 2)``.
    sample_rate : float
        [Hz]

    Returns
    -------
    b, a : ndarray, shape (3,)
        Numerator and denominator, ``a[0] = 1``.
    """
    K = np.tan(np.pi * cutoff / sample_rate)
    root2 = np.sqrt(2.0)
    norm = 1.0 / (1.0 + root2 * K + K * K)
    b0 = K * K * norm
    b = np.array([b0, 2.0 * b0, b0])
    a = np.array([1.0, 2.0 * (K * K - 1.0) * norm, (1.0 - root2 * K + K * K) * norm])
    return b, a


class LowPass:
    """Second-order Butterworth low-pass, one sample per call.

    Direct form II transposed, with the state started at the steady state of
    the first input so that a constant signal passes without a transient::

        y  = b0 x + s1
        s1 = b1 x - a1 y + s2
        s2 = b2 x - a2 y

    Parameters
    ----------
    cutoff : float or ndarray, shape (n,)
        Cut-off frequency [Hz]; 0 means no filtering. Below ``sample_rate / 2``.
    sample_rate : float
        [Hz]
    n : int
        Number of cases.
    """

    def __init__(self, cutoff: float | np.ndarray, sample_rate: float, n: int) -> None:
        cutoffs = np.broadcast_to(np.asarray(cutoff, dtype=float), (n,))
        if np.any(cutoffs >= sample_rate / 2.0):
            raise ValueError(f"cut-off must be below the Nyquist frequency {sample_rate / 2} Hz")
        coefficients = np.empty((n, 5))
        for value in sorted(set(cutoffs.tolist())):  # (np.unique would import numpy.ma)
            if value > 0.0:
                b, a = butterworth2(float(value), sample_rate)
            else:
                b, a = np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
            coefficients[cutoffs == value] = [b[0], b[1], b[2], a[1], a[2]]
        self.b0, self.b1, self.b2, self.a1, self.a2 = coefficients.T.copy()
        # steady-state state per unit input (scipy.signal.lfilter_zi, in closed form)
        self._zi1 = (
            self.b1
            + self.b2
            - (self.a1 + self.a2) * (self.b0 + self.b1 + self.b2) / (1.0 + self.a1 + self.a2)
        )
        self._zi2 = self.b2 - self.a2 * (self.b0 + self.b1 + self.b2) / (1.0 + self.a1 + self.a2)
        #: the filter's state (None until the first sample)
        self.s1: np.ndarray | None = None
        self.s2: np.ndarray | None = None
        self.passthrough = bool(np.all(cutoffs == 0.0))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Filter one sample ``x`` (shape (n,)) and return the output."""
        if self.passthrough:
            return x
        s1, s2 = self.s1, self.s2
        if s1 is None or s2 is None:  # the first sample: both start together
            s1 = self._zi1 * x
            s2 = self._zi2 * x
        y = self.b0 * x + s1
        self.s1 = self.b1 * x - self.a1 * y + s2
        self.s2 = self.b2 * x - self.a2 * y
        return y


class Differentiator:
    """Numerical derivative through a :class:`LowPass`: ``LPF((x_k - x_{k-1}) / dt)``.

    The first sample gives a zero derivative. Parameters: those of
    :class:`LowPass` (``cutoff`` [Hz], ``sample_rate`` [Hz], ``n`` cases).
    """

    def __init__(self, cutoff: float | np.ndarray, sample_rate: float, n: int) -> None:
        self.lowpass = LowPass(cutoff, sample_rate, n)
        self.rate = sample_rate
        self.previous: np.ndarray | None = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Derivative estimate [unit of x per second] at this sample."""
        if self.previous is None:
            self.previous = x
        difference = (x - self.previous) * self.rate
        self.previous = x
        return self.lowpass(difference)


class ButterworthDerivatives:
    """Position and its two derivatives through one Butterworth cut-off (paper section 4).

    ``x_f = LPF(x)``, ``x' = LPF(Δx / dt)``, ``x'' = LPF(Δx' / dt)``: the
    chain by which the paper's rig estimates motion without a velocity or
    acceleration sensor. Parameters: those of :class:`LowPass` (``cutoff``
    [Hz], below ``sample_rate / 2`` [Hz], ``n`` cases).
    """

    def __init__(self, cutoff: float | np.ndarray, sample_rate: float, n: int) -> None:
        self.position = LowPass(cutoff, sample_rate, n)
        self.velocity = Differentiator(cutoff, sample_rate, n)
        self.acceleration = Differentiator(cutoff, sample_rate, n)

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Filtered position [m], velocity [m/s], acceleration [m/s^2], each shape (n,)."""
        v = self.velocity(x)
        return self.position(x), v, self.acceleration(v)
