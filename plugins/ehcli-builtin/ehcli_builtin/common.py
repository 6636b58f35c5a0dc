"""What the paper's force controllers share: velocity, desired pressure, the outer loop.

Desired pressure (eq. 23, with the optional outer force loop beyond the paper):

    x3d = (F_d + κ θ̂ F̂_f(v_ff) + Ki ∫ (F_d - F̂) dt) / A

F̂_f is the friction model's own estimate at the ``feedforward_velocity``
v_ff:

- ``measured``: the fed-back velocity v (the paper's way);
- ``desired``: the desired velocity x2d (from F_d through the known m, k, b);
- ``desired-sign``: the sign of x2d with the magnitude of v. With Table 1's
  Stribeck slope (1144 N s/m, more than the environment's b = 310 N s/m) the
  friction force falls faster with speed than the damper's rises: the mass
  sees negative damping in the Stribeck range, and a feedforward that takes
  its sign from a noisy measured velocity flips ±Fs on noise near every
  reversal, which is what makes C2 hunt. The desired velocity's sign flips
  once per reversal, where the friction does; the measured speed keeps the
  Stribeck magnitude of the actual motion.

``feedforward_lead`` [s] takes x2d that far ahead, ``x2d + lead x2d'``
(the reference is known): the feedforward then flips the friction before
the reversal by about the valve's lag, beyond the paper.

θ̂ is the friction's magnitude against the model's: ``feedforward_scale``,
the magnitude assumed (the paper's exact knowledge at 1), or, beyond the
paper, with ``friction_rate`` > 0, adapted on-line from the friction the
measurements show, ``A P_L − F̂`` (paper eq. 4), starting from
``feedforward_scale`` (:class:`ehcli.api.FrictionMagnitudeEstimate`,
docs/model.md section 3). A float key, not a mode, switches it: cases with
and without it share a batch (the rate 0 holds θ̂ exactly).
κ, ``friction_margin``, over- or under-compensates the magnitude on
purpose (a loop may track best a little above the true friction).

F̂ = m x'' + k x + b x' is the force estimate from the measured
position (no load cell, as on the paper's rig): the estimator's (``[estimator]``,
Kalman by default) when it runs, else a Butterworth-filtered differentiation
at ``force_estimate_cutoff``. Friction acts outside the
pressure loop, so a pressure-tracking law cannot see it; the outer loop
closes on the estimated force instead.

The arithmetic is :mod:`ehcli_builtin.force_law`'s kernel (one source for
both loops); this module holds the keys and the blocks it is set up from.
"""

from typing import ClassVar, Literal, Self, cast

import numpy as np
from pydantic import BaseModel, Field, model_validator

from ehcli.api import (
    Controller,
    ExperimentContext,
    FilteredForceEstimate,
    FrictionMagnitudeEstimate,
    LowPass,
    PluginParams,
    Signal,
    VelocityName,
    VelocitySource,
)

__all__ = ["ForceController", "ForceControllerParams"]


class ForceControllerParams(PluginParams):
    """Keys shared by the paper's controllers."""

    velocity: VelocityName = Field(
        "butterworth", description="velocity source; 'true' is for analysis only"
    )
    velocity_cutoff: float = Field(150.0, gt=0.0, description="Hz")
    pressure_cutoff: float = Field(0.0, ge=0.0, description="Hz, 0 = unfiltered")
    friction_feedforward: bool = False
    feedforward_velocity: Literal["desired", "measured", "desired-sign"] = Field(
        "measured",
        description="velocity the friction estimate of eq. 23 is taken at; "
        "desired-sign: the desired velocity's sign, the measured speed",
    )
    feedforward_scale: float = Field(
        1.0,
        ge=0.0,
        le=10.0,
        description="the friction's magnitude assumed against the model's (where an adapted "
        "one starts), -",
    )
    feedforward_lead: float = Field(
        0.0,
        ge=0.0,
        le=0.1,
        description=("s: the desired velocity taken this far ahead (desired and desired-sign)"),
    )
    friction_rate: float = Field(
        0.0,
        ge=0.0,
        le=1.0e3,
        description="1/s: rate of the feedforward's magnitude adapted on-line while sliding; "
        "0 = fixed at feedforward_scale (the paper's)",
    )
    friction_min_speed: float = Field(
        5.0e-3, ge=0.0, le=1.0, description="m/s: below this speed the magnitude is not adapted"
    )
    friction_holdoff: float = Field(
        0.03,
        ge=0.0,
        le=1.0,
        description="s: sliding one way this long (past a reversal's transient) before it adapts",
    )
    friction_scale_min: float = Field(
        0.5, ge=0.0, le=10.0, description="projection floor of the adapted magnitude, -"
    )
    friction_scale_max: float = Field(
        2.0, ge=0.0, le=10.0, description="projection ceiling of the adapted magnitude, -"
    )
    friction_margin: float = Field(
        1.0,
        ge=0.5,
        le=2.0,
        description="factor on the friction feedforward, - (1 = the magnitude assumed or adapted)",
    )
    force_loop_Ki: float = Field(0.0, ge=0.0, description="outer force loop gain, 1/s; 0 = off")
    force_estimate_cutoff: float = Field(70.0, gt=0.0, description="Hz, filter of F̂")

    @model_validator(mode="after")
    def _magnitude_starts_within_its_bounds(self) -> Self:
        if self.friction_rate == 0.0:
            return self
        if self.friction_scale_min > self.friction_scale_max:
            raise ValueError(
                f"friction_scale_min ({self.friction_scale_min}) must not exceed "
                f"friction_scale_max ({self.friction_scale_max})"
            )
        if not self.friction_scale_min <= self.feedforward_scale <= self.friction_scale_max:
            raise ValueError(
                f"feedforward_scale ({self.feedforward_scale}), where the adapted magnitude "
                f"starts, must lie in [friction_scale_min, friction_scale_max] = "
                f"[{self.friction_scale_min}, {self.friction_scale_max}]"
            )
        return self


class ForceController(Controller):
    """Base of the paper's controllers: their shared keys, needs and blocks.

    ``setup()`` builds the blocks whose coefficients and initial values the
    law's rows take (:func:`ehcli_builtin.force_law.force_law_rows`); the law
    itself, the desired pressure above included, is
    :mod:`ehcli_builtin.force_law`'s kernel, which both loops run.
    """

    api_version = "2.1"

    Params: ClassVar[type[ForceControllerParams]] = ForceControllerParams
    SIGNALS = {
        "x3d": Signal("Pa", "pressure", "x3d"),
        "force_hat": Signal("N", "force", "F̂"),
        "friction_hat": Signal("N", "friction-estimate", "F̂_f"),
        "friction_observed": Signal("N", "friction-estimate", "A P_L - F̂"),
        "friction_scale": Signal("", "friction-scale", "θ̂_f"),
    }
    #: Cut-off keys [Hz], each checked against the Nyquist frequency.
    CUTOFFS: tuple[str, ...] = ("velocity_cutoff", "pressure_cutoff", "force_estimate_cutoff")

    @classmethod
    def needs(cls, params: BaseModel) -> dict[str, str]:
        """The estimator for ``velocity = "kalman"``, the true state for ``"true"``."""
        keys = cast(ForceControllerParams, params)  # a validated cls.Params: one of these
        needs = {
            need: "velocity"
            for need in {"kalman": ["estimator"], "true": ["true_state"]}.get(keys.velocity, [])
        }
        if keys.friction_feedforward:
            needs["friction_estimate"] = "friction_feedforward"
        return needs

    @classmethod
    def check_context(cls, params: BaseModel, context: ExperimentContext) -> dict[str, str]:
        """Every cut-off below the Nyquist frequency."""
        return context.cutoffs_below_nyquist(params, *cls.CUTOFFS)

    def setup(self) -> None:
        super().setup()
        params, plant, n, dt = self.params, self.plant, self.n, self.dt
        rate = 1.0 / dt
        self.velocity = VelocitySource(params.velocity, params.velocity_cutoff, rate, n)
        self.pressure_filter = LowPass(params.pressure_cutoff, rate, n)
        self.force_estimate = FilteredForceEstimate(
            plant.m, plant.k, plant.b, params.force_estimate_cutoff, rate, n
        )
        # float keys are arrays over the batch: the loop is on when any case has it
        self.force_loop = bool(np.any(params.force_loop_Ki > 0.0))
        # the adapted magnitude, with the feedforward it scales: on when any case adapts
        # (a rate of 0 holds the others' exactly)
        self.adapts_friction = params.friction_feedforward and bool(
            np.any(params.friction_rate > 0.0)
        )
        self.friction_magnitude = FrictionMagnitudeEstimate(
            params.feedforward_scale,
            params.friction_rate,
            params.friction_min_speed,
            params.friction_holdoff,
            params.friction_scale_min,
            params.friction_scale_max,
            dt,
            n,
        )
