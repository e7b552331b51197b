"""What an experiment is (`Config`: its fields, presets, grids, rules and files) and how a run
executes (`Execution`). Nothing here imports JAX, so the CLI parses and validates before it starts."""

from jaxlander.config.choices import (
    ALGOS,
    EPS_DECAY_UNITS,
    EPS_SCHEDULES,
    LOSSES,
    PARAMS,
    PER_AGENT,
    PRECISIONS,
    PRESET_NAMES,
    SOLVED_BY,
    TARGET_UPDATES,
    VARIABLE_FIELDS,
    relevant,
)
from jaxlander.config.execution import Execution
from jaxlander.config.experiment import (
    FAST_EVALUATION,
    Config,
    check_run,
    describe,
    differing_fields,
    field_docs,
    members,
    preset,
    validate,
    variant_configs,
    varied,
)
from jaxlander.config.grid import grid
from jaxlander.errors import ConfigError

__all__ = [
    "ALGOS",
    "Config",
    "ConfigError",
    "EPS_DECAY_UNITS",
    "EPS_SCHEDULES",
    "Execution",
    "FAST_EVALUATION",
    "LOSSES",
    "PARAMS",
    "PER_AGENT",
    "PRECISIONS",
    "PRESET_NAMES",
    "SOLVED_BY",
    "TARGET_UPDATES",
    "VARIABLE_FIELDS",
    "check_run",
    "describe",
    "differing_fields",
    "field_docs",
    "grid",
    "members",
    "preset",
    "relevant",
    "validate",
    "variant_configs",
    "varied",
]
