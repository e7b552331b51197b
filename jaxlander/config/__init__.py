"""config."""

from jaxlander.config.experiment import (
    Config,
    ConfigError,
    EPS_DECAY_UNITS,
    EPS_SCHEDULES,
    FAST_EVALUATION,
    LOSSES,
    PARAMS,
    PRECISIONS,
    PRESET_NAMES,
    SOLVED_BY,
    TARGET_UPDATES,
    VARIABLE_FIELDS,
    describe,
    field_docs,
    grid,
    members,
    preset,
    relevant,
    validate,
    variant_configs,
    varied,
)

__all__ = ["Config", "ConfigError", "EPS_DECAY_UNITS", "EPS_SCHEDULES", "FAST_EVALUATION", "LOSSES", "PARAMS", "PRECISIONS", "PRESET_NAMES", "SOLVED_BY", "TARGET_UPDATES", "VARIABLE_FIELDS", "describe", "field_docs", "grid", "members", "preset", "relevant", "validate", "variant_configs", "varied"]
