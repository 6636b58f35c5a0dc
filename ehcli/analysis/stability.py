"""When a closed loop has run away: the rule behind the ``unstable`` status.

A simulated case that ran to the end (not ``diverged``: its state stayed
finite and ``|p_load| <= 2 Ps``) is ``unstable`` when, over its metrics
window, any of these holds:

1. **The valve bangs**: the command sits at its limit (``|u| >= u_max``)
   over more than :data:`SATURATION_LIMIT` of the window. A regulating loop
   uses the valve's range now and then; a runaway switches it from end to
   end.
2. **The force no longer follows**: the force error's rms exceeds both
   :data:`ERROR_LIMIT` times the reference's own rms about its mean (a loop
   that held the mean force would do that well) and :data:`CAPACITY_SHARE`
   of the actuator's force capacity ``A Ps``, the second for a reference
   that is constant in the window, whose rms about its mean is zero.
3. **The error grows**: its rms over the window's last quarter is more than
   :data:`GROWTH_LIMIT` times that over the first quarter, with the
   window's error rms above :data:`GROWTH_FLOOR` of ``A Ps`` (so that a
   small error that settles and wanders with the sensor noise is not
   taken for a growing one).

Measured on the shipped experiments (Karnopp friction, noise on): every
one saturates 0 % of its window; the paper's controllers' errors are at
most 0.33 of the reference's rms about its mean (the PI baseline's, which
barely moves the force, 1.0), the open-loop and step runs' 0.064 of ``A Ps``
(3380 N for the paper's plant), and the growth at most 1.21. The C1 runaways
of the ``ehcli tune`` issue (2 Hz, 250 N amplitude) saturate 39-52 % of the
window with errors of 1500-1750 N rms, 16-19 times the reference's and
0.45-0.52 of ``A Ps``. A replay is open loop (the controller's commands
drive nothing), so the rule is for simulated cases only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

__all__ = [
    "CAPACITY_SHARE",
    "ERROR_LIMIT",
    "GROWTH_FLOOR",
    "GROWTH_LIMIT",
    "SATURATION_LIMIT",
    "unstable_reason",
]

#: Rule 1: share of the window with the command at its limit.
SATURATION_LIMIT = 0.25
#: Rule 2: force error rms over the reference's rms about its mean ...
ERROR_LIMIT = 2.0
#: ... and over this share of the actuator's force capacity A Ps.
CAPACITY_SHARE = 0.1
#: Rule 3: error rms of the window's last quarter over its first quarter ...
GROWTH_LIMIT = 3.0
#: ... with the last quarter's error rms above this share of A Ps.
GROWTH_FLOOR = 0.02


def _above(value: float, limit: float) -> bool:
    return math.isfinite(value) and value > limit


def unstable_reason(metrics: Mapping[str, float], capacity: float) -> str | None:
    """Why a case's loop ran away, in one line; None when it did not.

    Parameters
    ----------
    metrics : mapping
        The case's tracking metrics (:func:`ehcli.analysis.metrics.tracking_metrics`):
        ``saturation_fraction``, ``rms_error``, ``relative_rms_error``,
        ``error_growth``.
    capacity : float
        The actuator's force capacity ``A Ps`` [N].

    Returns
    -------
    str or None
        E.g. ``unstable: valve saturated 45 % of the metrics window (limit 25 %)``.
    """
    reasons = []
    saturated = metrics.get("saturation_fraction", math.nan)
    if _above(saturated, SATURATION_LIMIT):
        reasons.append(
            f"valve saturated {100 * saturated:.0f} % of the metrics window "
            f"(limit {100 * SATURATION_LIMIT:.0f} %)"
        )
    rms = metrics.get("rms_error", math.nan)
    relative = metrics.get("relative_rms_error", math.nan)
    # a reference constant in the window has no relative error: the capacity alone
    follows = math.isfinite(relative) and relative <= ERROR_LIMIT
    if _above(rms, CAPACITY_SHARE * capacity) and not follows:
        against = (
            f"{relative:.3g}x the reference's rms about its mean, "
            if math.isfinite(relative)
            else ""
        )
        reasons.append(
            f"force error {rms:.4g} N rms ({against}{rms / capacity:.2g} of A Ps = "
            f"{capacity:.4g} N)"
        )
    growth = metrics.get("error_growth", math.nan)
    if _above(growth, GROWTH_LIMIT) and _above(rms, GROWTH_FLOOR * capacity):
        reasons.append(
            f"force error grows {growth:.3g}x from the window's first quarter to its last "
            f"(limit {GROWTH_LIMIT:g}x)"
        )
    if not reasons:
        return None
    return "unstable: " + "; ".join(reasons)
