"""The experiment file: its tables, sweeps expanded into cases, overrides, recordings.

Layer: config imports only :mod:`ehcli.plugin` (to validate a plugin's
table) and :mod:`ehcli.errors`; the engine, the store and the analysis build
on it. See docs/design.md section 3.
"""

from ehcli.config.experiment import (
    Case,
    Experiment,
    build_case,
    experiment_context,
    load_experiment,
    resolved_plant,
    validate_base,
)
from ehcli.config.overrides import apply_overrides, parse_override, read_toml
from ehcli.config.tables import AUTO_TIMESERIES_CASES, ExperimentFile, PlantTable

__all__ = [
    "AUTO_TIMESERIES_CASES",
    "Case",
    "Experiment",
    "ExperimentFile",
    "PlantTable",
    "apply_overrides",
    "build_case",
    "experiment_context",
    "load_experiment",
    "parse_override",
    "read_toml",
    "resolved_plant",
    "validate_base",
]
