"""Standard errors, intervals and correlations of a fit, from its Jacobian at the optimum.

The fit minimizes ``S(z) = sum r_i(z)^2`` over the keys' unit-box
coordinates ``z`` (``log10`` of the value for a key on a log scale, see
:class:`ehcli.tune.spec.KeyRange`), ``r`` the weighted residuals. At the
optimum, with ``J = dr/dz`` (N samples, p keys) and the residual variance
``s^2 = S / (N - p)``, the usual least-squares covariance is

    cov(z) = s^2 (J'J)^-1                   (Gauss-Newton; Bates & Watts 1988, ch. 2)

Each key's standard error is the square root of its diagonal, its interval
``z +- q se`` (q the normal quantile of the level, 1.96 for 95 %) mapped
back to values (asymmetric on a log scale), and the correlations are
``cov_jk / (se_j se_k)``. A key the data do not see gets a standard error
wider than its bounds: the caller holds it (:func:`unseen`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from ehcli.tune.spec import KeyRange

__all__ = [
    "Interval",
    "Uncertainty",
    "from_jacobian",
    "interval",
    "quantile",
    "unseen",
    "value_at",
]


def quantile(level: float) -> float:
    """The two-sided normal quantile of ``level`` (1.96 for 0.95)."""
    return NormalDist().inv_cdf(0.5 + level / 2.0)


def value_at(bounds: KeyRange, z: float) -> float:
    """The value at unit coordinate ``z``, unclipped and unrounded (``z`` may leave [0, 1])."""
    if bounds.scale == "log":
        low, high = math.log10(bounds.low), math.log10(bounds.high)
        return 10.0 ** (low + z * (high - low))
    return bounds.low + z * (bounds.high - bounds.low)


def _dvalue_dz(bounds: KeyRange, value: float) -> float:
    if bounds.scale == "log":
        return value * math.log(10.0) * (math.log10(bounds.high) - math.log10(bounds.low))
    return bounds.high - bounds.low


@dataclass
class Interval:
    """One key's estimate: value, standard error and interval, in the key's unit."""

    value: float
    se: float  # by the delta method, dvalue/dz * se(z)
    low: float
    high: float


def interval(bounds: KeyRange, z: float, se_z: float, level: float) -> Interval:
    """A key's estimate from its unit coordinate and its standard error there."""
    q = quantile(level)
    value = value_at(bounds, z)
    return Interval(
        value,
        abs(_dvalue_dz(bounds, value)) * se_z,
        value_at(bounds, z - q * se_z),
        value_at(bounds, z + q * se_z),
    )


@dataclass
class Uncertainty:
    """The covariance of the fitted keys' unit coordinates and what follows from it."""

    keys: list[str]
    covariance: np.ndarray  # (p, p), unit coordinates
    s2: float  # residual variance, weighted units
    dof: int

    @property
    def se(self) -> np.ndarray:
        """Standard errors in unit coordinates, shape (p,)."""
        return np.sqrt(np.maximum(np.diag(self.covariance), 0.0))

    @property
    def correlation(self) -> np.ndarray:
        """The correlation matrix, shape (p, p) (NaN where a standard error is 0 or inf)."""
        se = self.se
        with np.errstate(divide="ignore", invalid="ignore"):
            out = self.covariance / np.outer(se, se)
        np.fill_diagonal(out, 1.0)
        return out


def from_jacobian(keys: Sequence[str], jacobian: np.ndarray, residuals: np.ndarray) -> Uncertainty:
    """``cov = s^2 (J'J)^-1`` at the optimum (see the module's docstring).

    Parameters
    ----------
    keys : sequence of str
        The fitted keys, one column of ``jacobian`` each.
    jacobian : ndarray, shape (N, p)
        ``dr/dz`` of the weighted residuals at the optimum.
    residuals : ndarray, shape (N,)
        The weighted residuals there.

    Returns
    -------
    Uncertainty
        A singular ``J'J`` (a key that moves nothing) gives that key an
        infinite variance, the others the variance of the rest alone.
    """
    n, p = jacobian.shape
    dof = max(n - p, 1)
    s2 = float(residuals @ residuals) / dof
    information = jacobian.T @ jacobian
    covariance = np.full((p, p), np.nan)
    seen = np.diag(information) > 0.0
    if seen.any():
        index = np.flatnonzero(seen)
        block = information[np.ix_(index, index)]
        # by its eigenvectors, each eigenvalue floored far below the largest: a direction
        # the data do not see (keys that only trade off) gets a huge variance, not an error
        # (nor, as a pseudo-inverse would give it, none)
        eigenvalues, vectors = np.linalg.eigh(block)
        floor = max(float(eigenvalues.max()), np.finfo(float).tiny) * 1e-18
        inverse = (vectors / np.maximum(eigenvalues, floor)) @ vectors.T
        covariance[np.ix_(index, index)] = s2 * inverse
    covariance[~seen, ~seen] = np.inf
    return Uncertainty(list(keys), covariance, s2, dof)


def unseen(jacobian_noise: np.ndarray, level: float) -> np.ndarray:
    """Which keys the data do not see: alone, their interval would span their bounds.

    Parameters
    ----------
    jacobian_noise : ndarray, shape (N, p)
        ``dr/dz`` of the residuals in units of each channel's noise (so that
        ``J'J`` is the Fisher information of unit-variance noise).
    level : float
        Of the intervals.

    Returns
    -------
    ndarray of bool, shape (p,)
        True where ``q / sqrt(F_jj) > 1/2``: even with every other key known,
        the key's interval would be wider than its whole range.
    """
    information = np.sum(jacobian_noise**2, axis=0)
    with np.errstate(divide="ignore"):
        half_width = quantile(level) / np.sqrt(information)
    return half_width > 0.5
