"""The experiment file: its schema, sweeps expanded into cases, overrides.

Layer: config imports only :mod:`ehcli.plugin` (to validate a plugin's
table) and :mod:`ehcli.errors`; the engine, the store and the analysis build
on it. See the README's design section.
"""

from ehcli.config.experiment import (
    AUTO_TIMESERIES_CASES,
    Case,
    Experiment,
    ExperimentFile,
    PlantTable,
    apply_overrides,
    build_case,
    load_experiment,
    parse_override,
    read_toml,
    resolved_plant,
    validate_base,
)

__all__ = [
    "AUTO_TIMESERIES_CASES",
    "Case",
    "Experiment",
    "ExperimentFile",
    "PlantTable",
    "apply_overrides",
    "build_case",
    "load_experiment",
    "parse_override",
    "read_toml",
    "resolved_plant",
    "validate_base",
]
