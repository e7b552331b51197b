"""Experiment files: `jaxlander train --config FILE` (TOML, YAML or JSON) and `--print-config`.

A file holds Config fields by name (dashes or underscores), and may hold Execution's run-layout
fields (execution.RUN_FIELDS) beside them. It overrides the preset and explicit flags override it.
A list for a field of config.VARIABLE_FIELDS is a grid. A run's own config.json is a valid file,
and `zoo:ENV_ID` reads the packaged zoo file of that env (config/zoo/). Values are checked against
each field's type here, so a typo is one line naming the file and the key.

The errors meet newcomers' habits: YAML's `1e-3` is read as the float YAML 1.2 means;
Stable-Baselines3 and rl-baselines3-zoo names (`learning_rate`, `target_update_interval`, ...)
are answered with jaxlander's name and what differs in units; a list for a field that cannot vary
says which fields can; a value a rule refuses is reworded in cli.args to name the file and key."""

from __future__ import annotations

import dataclasses
import difflib
import importlib.resources
import json
import math
import re
import tomllib
import typing
from pathlib import Path

import yaml

from jaxlander.config import families
from jaxlander.config.choices import VARIABLE_FIELDS
from jaxlander.config.execution import RUN_FIELDS, Execution
from jaxlander.config.experiment import Config, ConfigError, variant_configs
from jaxlander.config.programs import describe_programs

_NONE = ("none", "null", "")  # how an unset Optional field is written (TOML has no null)

# Stable-Baselines3 / rl-baselines3-zoo DQN names -> (jaxlander's field, what differs or "").
SB3_NAMES = {
    "learning_rate": ("lr", ""),
    "exploration_final_eps": ("eps_min", ""),
    "exploration_initial_eps": ("eps_start", ""),
    "exploration_fraction": (
        "eps_decay_steps",
        'with eps_schedule = "linear"; it counts env steps per agent, '
        "not a fraction of the run (fraction x total_steps)",
    ),
    "target_update_interval": (
        "target_period",
        "counted in gradient steps, not env steps (SB3's env steps / train_freq x gradient_steps)",
    ),
    "train_freq": (
        "updates_per_step",
        "jaxlander takes updates_per_step gradient steps every vector step of "
        "num_envs env steps: SB3's gradient_steps / train_freq is "
        "updates_per_step / num_envs",
    ),
    "gradient_steps": (
        "updates_per_step",
        "gradient steps per vector step (num_envs env steps), not per train_freq env steps",
    ),
    "n_timesteps": ("total_steps", "env steps per agent"),
    "n_envs": ("num_envs", ""),
    "seed": ("seeds", "a list: one agent per seed"),
    "env": ("env_id", ""),
    "policy_kwargs": ("hidden", "the MLP's widths, SB3's net_arch: hidden = [256, 256]"),
    "net_arch": ("hidden", ""),
    "exploration_rate": ("eps_start", ""),
    "double_q": ("algo", 'algo = "double_dqn"'),
}
ALIASES = {"env_import": "env_imports", "import": "imports"}  # the flags' names (--env-import, --import) in a file


class _Loader(yaml.SafeLoader):
    """YAML that reads `1e-3` as a float (YAML 1.2; PyYAML's 1.1 resolver wants a dot: `1.0e-3`)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:\d[\d_]*)(?:\.\d*)?[eE][-+]?\d+$"),
    list("-+0123456789"),
)


ZOO = "zoo:"


def _zoo_dir():
    return importlib.resources.files("jaxlander.config") / "zoo"


def zoo_envs() -> list:
    """The env ids the packaged zoo has a tuned file for, sorted."""
    return sorted(p.name[: -len(".toml")] for p in _zoo_dir().iterdir() if p.name.endswith(".toml"))


def zoo_file(env_id: str) -> Path:
    """The packaged zoo file of `env_id` (`--config zoo:ENV_ID`); ConfigError naming those there are."""
    if env_id not in zoo_envs():
        raise ConfigError(
            f"--config {ZOO}{env_id}: the zoo has no file for {env_id!r}; it has "
            f"{', '.join(ZOO + e for e in zoo_envs())}"
        )
    return Path(str(_zoo_dir() / f"{env_id}.toml"))


def read_config_file(path) -> dict:
    """The Config fields in `path` (.toml, .yaml/.yml or .json, or `zoo:ENV_ID` for the packaged zoo's
    file of that env) as {field: value}; a VARIABLE_FIELDS value may be a list (a grid). Raises
    ConfigError (one line) for an unreadable file, an unknown key (naming the nearest valid one) or a
    value of the wrong type."""
    if str(path).startswith(ZOO):
        path = zoo_file(str(path)[len(ZOO) :])
    path = Path(path)
    if path.suffix not in (".toml", ".yaml", ".yml", ".json"):
        raise ConfigError(f"--config {path}: use a .toml, .yaml, .yml or .json file")
    try:
        text = path.read_text()
        if path.suffix == ".toml":
            data = tomllib.loads(text)
        elif path.suffix == ".json":
            data = json.loads(text)
        else:
            data = yaml.load(text, Loader=_Loader)
    except Exception as exc:  # noqa: BLE001 - OSError, or the format's own error (yaml's is not a ValueError)
        raise ConfigError(f"--config {path}: cannot read it ({' '.join(str(exc).split())})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"--config {path}: expected a table of config fields, got a {type(data).__name__}")
    return {name: _checked(path, name, value) for name, value in ((_field(path, k), v) for k, v in data.items())}


def _field(path: Path, key) -> str:
    names = [f.name for f in dataclasses.fields(Config) if f.name != "algo_options"] + list(RUN_FIELDS)
    names += list(families.HYPERS)  # the families' own hyperparameters, a key each
    name = str(key).replace("-", "_")
    name = ALIASES.get(name, name)
    if name not in names and name in SB3_NAMES:
        ours, differs = SB3_NAMES[name]
        raise ConfigError(
            f"--config {path}: unknown key {key!r}; jaxlander calls it {ours!r} (Stable-Baselines3's "
            f"{name}){': ' + differs if differs else ''}"
        )
    if name not in names:
        near = difflib.get_close_matches(name, names, n=1)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise ConfigError(f"--config {path}: unknown key {key!r}{hint}")
    return name


def _hyper(path: Path, h: families.Hyper, value):
    """A family's hyperparameter `h` as its type takes it (a per-agent one's list item by item)."""
    if isinstance(value, list) and h.kind == "per_agent":
        if not value:
            raise ConfigError(f"--config {path}: {h.name} is an empty list")
        return [_hyper(path, h, v) for v in value]
    kind = "bool" if h.type is families.bool_flag else getattr(h.type, "__name__", "value")
    if isinstance(value, (list, dict)) or (isinstance(value, bool) and h.type in (int, float)):
        raise ConfigError(f"--config {path}: {h.name} takes one {kind}, got {value!r}")
    try:
        return h.type(value)
    except (TypeError, ValueError):
        raise ConfigError(f"--config {path}: {h.name} takes a {kind}, got {value!r}") from None


def _checked(path: Path, name: str, value):
    """`value` as field `name` takes it (lists of a VARIABLE_FIELDS field checked item by item)."""
    if name == "variants":
        try:
            return tuple(tuple((str(k), v) for k, v in variant) for variant in value)
        except (TypeError, ValueError):
            raise ConfigError(f"--config {path}: variants must be lists of [field, value] pairs") from None
    if name == "env_kwargs":  # a table (or a JSON string, as config.json and --print-config hold it)
        if not isinstance(value, (dict, str)):
            raise ConfigError(f"--config {path}: env_kwargs must be a table of keyword arguments, got {value!r}")
        return value
    if name in families.HYPERS:
        return _hyper(path, families.HYPERS[name][1], value)
    hint = typing.get_type_hints(Execution if name in RUN_FIELDS else Config)[name]
    if name in VARIABLE_FIELDS and isinstance(value, list):
        if not value:
            raise ConfigError(f"--config {path}: {name} is an empty list")
        return [_typed(path, name, hint, v) for v in value]
    if isinstance(value, list) and typing.get_origin(hint) is not tuple:
        raise ConfigError(
            f"--config {path}: {name} cannot be a grid (a list of values); the fields a grid may "
            f"vary are {', '.join(VARIABLE_FIELDS)}"
        )
    return _typed(path, name, hint, value)


def _typed(path: Path, name: str, hint, value):
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Union:  # Optional[x]
        if value is None or (isinstance(value, str) and value.lower() in _NONE):
            return None
        return _typed(path, name, next(a for a in args if a is not type(None)), value)
    if origin is tuple:
        kind, want = (str, "strings") if args[0] is str else (int, "integers")
        if isinstance(value, str) and kind is str:
            value = [value]
        if not isinstance(value, (list, tuple)) or not all(
            isinstance(v, str) if kind is str else _is_int(v) for v in value
        ):
            raise ConfigError(f"--config {path}: {name} must be a list of {want}, got {value!r}")
        return tuple(value)
    if origin is typing.Literal or hint is str:
        ok = isinstance(value, str) and (origin is not typing.Literal or value in args)
        want = f"one of {', '.join(args)}" if origin is typing.Literal else "a string"
    elif hint is bool:
        ok, want = isinstance(value, bool), "true or false"
    elif hint is int:
        ok, want = _is_int(value), "an integer"
    elif hint is float:
        ok, want = isinstance(value, (int, float)) and not isinstance(value, bool), "a number"
        value = float(value) if ok else value
    else:  # Any: the field's own validation decides
        ok, want = True, ""
    if not ok:
        raise ConfigError(f"--config {path}: {name} must be {want}, got {value!r}")
    return value


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def to_toml(config: Config, run_fields: dict | None = None) -> str:
    """`config` (and the Execution run-layout fields `run_fields`, if any) as a TOML file that
    `read_config_file` reads back to the same Config (and fields). Agents of several programs
    (config/programs.py) are named in comments first, each program with its agents."""
    groups = describe_programs(config)
    lines = (
        [f"# the agents train as {len(groups)} programs, each as learners of its own in one run directory:"]
        + [f"#   {name}: agents {', '.join(map(str, agents))}" for name, agents in groups]
        if len(groups) > 1
        else []
    )
    lines += [f"{k} = {_toml(v)}" for k, v in (run_fields or {}).items()]
    for f in dataclasses.fields(Config):
        value = getattr(config, f.name)
        if f.name == "algo_options":  # each family hyperparameter its own key (as config.json holds them)
            names = [n for v in variant_configs(config) for n in families.hypers_of(v.algo)]
            lines += [f"{n} = {_toml(getattr(config, n))}" for n in dict.fromkeys(names + [k for k, _ in value])]
            continue
        if f.name == "variants":
            if value:
                lines.append("variants = [" + ", ".join(_toml([list(kv) for kv in v]) for v in value) + "]")
            continue
        if f.name == "env_kwargs":
            value = config.env_kwargs_dict
        lines.append(f"{f.name} = {_toml('none' if value is None else value)}")
    return "\n".join(lines) + "\n"


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return (
            ("nan" if math.isnan(value) else ("inf" if value > 0 else "-inf"))
            if not math.isfinite(value)
            else repr(value)
        )
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string for anything a Config holds
    if isinstance(value, dict):  # env_kwargs: an inline table
        return (
            "{ " + ", ".join(f"{json.dumps(str(k))} = {_toml(v)}" for k, v in value.items()) + " }" if value else "{}"
        )
    return "[" + ", ".join(_toml(v) for v in value) + "]"
