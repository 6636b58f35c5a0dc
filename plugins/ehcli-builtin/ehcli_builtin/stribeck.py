"""Parameters shared by the models with a breakaway force above the Coulomb force."""

from typing import Self

from pydantic import Field, model_validator

from ehcli.api import PluginParams

__all__ = ["BreakawayParams"]


class BreakawayParams(PluginParams):
    """``Fs`` (breakaway) and ``Fc`` (Coulomb) forces, with Fc <= Fs."""

    Fs: float = Field(200.0, ge=0.0, description="breakaway (static) force, N")
    Fc: float = Field(131.0, ge=0.0, description="Coulomb force, N")

    @model_validator(mode="after")
    def _coulomb_below_breakaway(self) -> Self:
        if self.Fc > self.Fs:
            raise ValueError(f"Fc ({self.Fc}) must not exceed Fs ({self.Fs})")
        return self
