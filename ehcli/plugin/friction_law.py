"""Karnopp's stick band, for friction kernels (Karnopp 1985).

Inside a small band ``|v| < v_stick`` the velocity counts as zero: while the
other forces stay within the breakaway force the mass sticks (friction
balances them and the plant holds the velocity at zero); once they exceed it,
the mass breaks away in their direction against the breakaway force.
Outside the band the model's own slip law applies.
"""

import numba as nb

__all__ = ["karnopp_stick"]


@nb.njit(cache=True, inline="always")
def karnopp_stick(v, f_other, breakaway, v_stick, out):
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
    out : pointer to float64
        The kernel's output: ``out[0]`` friction [N], ``out[1]`` stick flag.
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
