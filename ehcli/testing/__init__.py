"""For plugin authors' tests: the conformance suite (also in :mod:`ehcli.api`)."""

from ehcli.testing.conformance import check_controller, check_friction_model, nominal_inputs

__all__ = ["check_controller", "check_friction_model", "nominal_inputs"]
