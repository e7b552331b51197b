"""A tuning search space: `jaxlander tune --space SPACE.toml`, one table per searched field.

    [lr]
    type = "float"          # Optuna's FloatDistribution; log = true for log-uniform
    low = 1e-4
    high = 3e-3
    [algo]
    type = "categorical"    # CategoricalDistribution; "int" is IntDistribution (step, log)
    choices = ["dqn", "double_dqn"]

Any per-agent field (config.choices.PER_AGENT) or shape field (SHAPE_FIELDS: shape groups,
api/tune.py) may be searched; a shared field is refused in one line, and each bound is checked by
the Config's rules. No Optuna here: api/trials.py turns a `Param` into its distribution."""

from __future__ import annotations

import dataclasses
import itertools
import math
import tomllib
from pathlib import Path
from typing import NamedTuple

import yaml

from jaxlander.config import families
from jaxlander.config.choices import SHAPE_FIELDS, VARIABLE_FIELDS, relevant
from jaxlander.config.experiment import Config, ConfigError, validate

# Optuna's samplers and pruners a tune may name (api/tune.py builds them; cli/parser.py offers them).
SAMPLERS = ("tpe", "random")
PRUNERS = ("median", "halving", "hyperband", "none")

KINDS = ("float", "uniform", "log_uniform", "int", "categorical")
# The fields a tune may search by shape group (SHAPE_FIELDS: each value is another compiled
# program), and each family's static hyperparameters (atoms, quantiles, noisy): another program each too.
STATIC_HYPERS = tuple(name for name, (_, h) in families.HYPERS.items() if h.kind == "static")
CATEGORICAL_ONLY = ("hidden", "prioritized", "dueling", "precision", "noisy")


class Param(NamedTuple):
    """One searched field: kind "float", "int" or "categorical", in Optuna's terms."""

    name: str
    kind: str
    low: float | int | None = None
    high: float | int | None = None
    log: bool = False
    step: float | int | None = None
    choices: tuple = ()

    def to_dict(self) -> dict:
        d = {"type": self.kind}
        if self.kind == "categorical":
            d["choices"] = list(self.choices)
        else:
            d.update(low=self.low, high=self.high, log=self.log)
            if self.step is not None:
                d["step"] = self.step
        return d

    @property
    def shape(self) -> bool:
        """Whether its values change the program's shapes (a tune runs a group per value)."""
        return self.name in SHAPE_FIELDS or self.name in STATIC_HYPERS

    def optuna_choices(self) -> tuple:
        """The choices as Optuna stores them: a layer list (64, 64) as the string "64-64"."""
        return tuple("-".join(map(str, c)) if isinstance(c, tuple) else c for c in self.choices)

    def config_value(self, value):
        """A value Optuna gave (optuna_choices' form) as the Config's."""
        if self.kind == "categorical" and isinstance(value, str) and self.name == "hidden":
            return tuple(int(w) for w in value.split("-"))
        return value


def config_values(params, values: dict) -> dict:
    """A trial's params (Optuna's values) as Config fields."""
    by_name = {p.name: p for p in params}
    return {k: by_name[k].config_value(v) if k in by_name else v for k, v in values.items()}


def read_space(path) -> dict:
    """The tables of a space file (.toml, .yaml or .json) as {field: {type, low, high, ...}}."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"--space {path}: cannot read it ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else yaml.safe_load(text)
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(
            f"--space {path}: not valid {path.suffix.lstrip('.') or 'TOML'} ({' '.join(str(exc).split())})"
        ) from None
    if not isinstance(data, dict):
        raise ConfigError(f"--space {path}: a table of fields, not a {type(data).__name__}")
    return data


def parse_space(data: dict, base: Config, where: str = "--space") -> tuple:
    """The Params of `data` (read_space's tables, or a dict in the library), each checked against
    `base`: the field exists, may be searched, and its bounds or choices are valid values there."""
    if not data:
        raise ConfigError(f"{where}: the space is empty; name at least one field to search")
    fields = {f.name for f in dataclasses.fields(Config)} | set(families.HYPERS)
    searchable = VARIABLE_FIELDS + SHAPE_FIELDS + STATIC_HYPERS
    params = []
    for name, spec in data.items():
        key = str(name).replace("-", "_")
        if key not in fields:
            raise ConfigError(
                f"{where}: unknown field {name!r}; the fields that may be searched are {', '.join(searchable)}"
            )
        if key not in searchable:
            raise ConfigError(
                f"{where}: {key} cannot be searched (it is shared by every agent of the population); "
                f"tune once per value of it instead. The fields that may be searched are "
                f"{', '.join(searchable)}"
            )
        params.append(_param(key, spec, base, where))
    for p in params:  # the agents of one trial program select their algo: one family's names only
        names = dict.fromkeys(families.of(a).name for a in p.choices) if p.name == "algo" else {}
        if len(names) > 1:
            raise ConfigError(
                f"{where}: algo's choices {', '.join(map(str, p.choices))} are of {len(names)} families "
                f"({', '.join(names)}), which train as separate programs; tune each family on its own"
            )
    _check_effect(params, base, where)
    return tuple(params)


def _check_effect(params: list, base: Config, where: str) -> None:
    """Refuse a field that no trial would use: --tau without soft target updates, an ε decay of the
    other schedule, PER's exponents without --prioritized (a categorical searched beside it counts)."""
    cats = [p for p in params if p.kind == "categorical"]
    bases = [
        base.replace(**dict(zip([p.name for p in cats], combo)))
        for combo in itertools.product(*[p.choices for p in cats])
    ]
    for p in params:
        if not any(relevant(c, p.name) for c in bases):
            raise ConfigError(
                f"{where}: {p.name} has no effect in the base config (see --{p.name.replace('_', '-')}'s "
                f"help: it needs another --target-update, --eps-schedule or --prioritized), so no trial "
                f"would use it"
            )


def _param(name: str, spec, base: Config, where: str) -> Param:
    at = f"{where}: {name}"
    if not isinstance(spec, dict):
        raise ConfigError(
            f'{at}: give a table {{type = ..., low = ..., high = ...}} or {{type = "categorical", '
            f"choices = [...]}}, not {spec!r}"
        )
    unknown = set(spec) - {"type", "low", "high", "log", "step", "choices"}
    if unknown:
        raise ConfigError(f"{at}: unknown key {sorted(unknown)[0]!r} (type, low, high, log, step, choices)")
    kind = spec.get("type")
    if kind not in KINDS:
        raise ConfigError(f"{at}: type must be one of {', '.join(KINDS)}, got {kind!r}")
    if name in CATEGORICAL_ONLY and kind != "categorical":
        example = "[[64, 64], [256, 256]]" if name == "hidden" else "[...]"
        raise ConfigError(f'{at}: {name} is searched as a categorical (type = "categorical", choices = {example})')
    if kind == "categorical":
        choices = spec.get("choices")
        if not isinstance(choices, list) or not choices:
            raise ConfigError(f"{at}: a categorical needs a non-empty list of choices")
        if name == "hidden":
            choices = [_layers(c, at) for c in choices]
        if len(set(map(repr, choices))) != len(choices):
            raise ConfigError(f"{at}: choices repeat a value: {choices}")
        for c in choices:
            _check_value(name, c, base, at)
        return Param(name, "categorical", choices=tuple(choices))
    if "low" not in spec or "high" not in spec:
        raise ConfigError(f"{at}: a {kind} range needs low and high")
    low, high = spec["low"], spec["high"]
    numbers = (int,) if kind == "int" else (int, float)
    for v in (low, high):
        if isinstance(v, bool) or not isinstance(v, numbers) or not math.isfinite(v):
            raise ConfigError(f"{at}: low and high must be {'integers' if kind == 'int' else 'numbers'}, got {v!r}")
    log = bool(spec.get("log", False)) or kind == "log_uniform"
    if low > high:
        raise ConfigError(f"{at}: the range is inverted (low {low} > high {high})")
    if low == high:
        raise ConfigError(f"{at}: the range is empty (low = high = {low}); fix the field in --config instead")
    if log and low <= 0:
        raise ConfigError(f"{at}: a log range needs low > 0, got {low}")
    step = spec.get("step")
    if step is not None and (isinstance(step, bool) or not isinstance(step, numbers) or step <= 0):
        raise ConfigError(f"{at}: step must be a positive number, got {step!r}")
    if step is not None and log:
        raise ConfigError(f"{at}: step and log cannot be combined (Optuna's rule)")
    for v in (low, high):
        _check_value(name, int(v) if kind == "int" else float(v), base, at)
    kind = "int" if kind == "int" else "float"
    return Param(
        name, kind, int(low) if kind == "int" else float(low), int(high) if kind == "int" else float(high), log, step
    )


def _layers(choice, at: str) -> tuple:
    """A hidden choice: a non-empty list of positive layer widths, as the Config's tuple."""
    if (
        not isinstance(choice, (list, tuple))
        or not choice
        or not all(isinstance(w, int) and not isinstance(w, bool) and w > 0 for w in choice)
    ):
        raise ConfigError(f"{at}: each choice is a list of layer widths, such as [64, 64], not {choice!r}")
    return tuple(choice)


def _check_value(name: str, value, base: Config, at: str) -> None:
    """`value` for `name` passes the Config's rules in `base` (the rule's own words, after the field)."""
    try:
        validate(base.replace(**{name: value}))
    except (ConfigError, TypeError, ValueError) as exc:
        raise ConfigError(f"{at}: {value!r} is not a valid value here ({' '.join(str(exc).split())})") from None


def space_dict(params) -> dict:
    """`params` as the tables a space file holds (for tune.json)."""
    return {p.name: p.to_dict() for p in params}
