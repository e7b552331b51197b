"""Algorithm families as declarations: what each `--algo` is, its own hyperparameters, the flags it
refuses and its parameter count, all JAX-free, so the CLI's flags, `--help`, validation,
experiment files and tune spaces read them before JAX is imported.

A family's JAX half (its `algorithms.protocol.Family`) lives in `Declaration.implementation`, a
module that `algorithms.registry` imports by name when a run needs it. The built-in families are
the modules named in `BUILT_IN` (one `config/families/<name>.py` each, holding `DECLARATION`);
`declare` adds one (the library's `jaxlander.register_algorithm` calls it for a user's family).
`FAMILY_OF` maps every `--algo` name to its family: a family may train several names (the DQN
family: `dqn`, `double_dqn` and every `register_td_target` name).

A family's own hyperparameters (`Hyper`) are fields of a `Config` like any other (`config.atoms`,
`config.replace(atoms=21)`, `--atoms 21`, `atoms = 21` in a file), kept in `Config.algo_options`.
"""

from __future__ import annotations

import importlib
import os
import sys
from dataclasses import dataclass
from typing import Any, Callable

from jaxlander.errors import ConfigError

# The built-in families: config/families/<name>.py each declares one (its DECLARATION).
BUILT_IN = ("dqn", "c51", "qrdqn", "rainbow")


def bool_flag(text) -> bool:
    """A boolean hyperparameter's value from a flag's text (true/false, yes/no, on/off, 1/0) or a bool."""
    if isinstance(text, bool):
        return text
    low = str(text).strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"expected true or false, got {text!r}")


@dataclass(frozen=True)
class Hyper:
    """One hyperparameter a family declares (a flag `--name-with-dashes`, a file key `name`).

    kind: "per_agent" (a number each agent of one program may have its own: v_min, σ₀, κ; grids
    and tune spaces may vary it), or "static" (compiled in: atoms, quantiles, noisy on/off;
    agents that differ in it train as separate programs)."""

    name: str
    default: Any
    help: str
    kind: str = "per_agent"  # "per_agent" | "static"
    type: Callable = float  # parses one flag value (int, float, bool_flag, str)
    check: Callable[[Any], str | None] = lambda value: None  # a one-line problem with a value, else None
    choices: tuple = ()  # for a str-valued option


@dataclass(frozen=True)
class Declaration:
    """A family: its `--algo` names, hyperparameters, rules and JAX implementation module.

    algos: each `--algo` name it trains -> whether that name needs a target network.
    hypers: its own hyperparameters (none may share a name with a Config field; a family may declare
        another family's Hyper object again, to share it: Rainbow and QR-DQN share C51's).
    refuse(config) -> a one-line reason a config cannot train with this family (a flag that does
        not apply: `--loss` for C51, `--eps-*` with noisy nets), or None.
    refuse_flag(name, config) -> a one-line reason the Config field `name`, given explicitly (a flag
        or a file key), does not apply to `config` of this family, or None: what `refuse` cannot
        tell from the values alone (`--loss mse` for C51 is the default value, and still refused).
    preset(name, algo) -> the Config fields the preset `name` sets for `algo` on top of its own
        (`--preset fast|report`; `{}` keeps the preset as it is).
    param_count(config, obs_dim, num_actions) -> the number of float32 weights of one agent's
        network (the memory estimate counts params, target params and Adam's two moments).
    implementation: the module whose `FAMILY` (an `algorithms.protocol.Family`) builds it.
    network(config, obs_dim, num_actions) -> its network in words, for an export's model card.
    """

    name: str
    algos: dict
    implementation: str
    param_count: Callable
    hypers: tuple = ()
    refuse: Callable = lambda config: None
    refuse_flag: Callable = lambda name, config: None
    preset: Callable = lambda name, algo: {}
    summary: str = ""  # one line for --help and the docs
    network: Callable = lambda config, obs_dim, num_actions: "Q-network"


DECLARED: dict[str, Declaration] = {}  # family name -> declaration
FAMILY_OF: dict[str, str] = {}  # --algo name -> family name
HYPERS: dict[str, tuple] = {}  # hyperparameter name -> (the first family declaring it, Hyper)
CONFIG_FIELDS: set = set()  # Config's own fields (experiment.py fills it): no hyperparameter may take one


def declare(decl: Declaration) -> Declaration:
    """Make every name of `decl.algos` a valid `--algo`, with its hyperparameters as Config fields."""
    for algo in decl.algos:
        if algo in FAMILY_OF:
            raise ValueError(f"an algorithm named {algo!r} is already registered")
    for h in decl.hypers:
        if h.name in CONFIG_FIELDS or (h.name in HYPERS and HYPERS[h.name][1] is not h):
            raise ValueError(f"hyperparameter {h.name!r} of family {decl.name!r} is already a config field")
    DECLARED[decl.name] = decl
    for algo in decl.algos:
        FAMILY_OF[algo] = decl.name
    for h in decl.hypers:
        HYPERS.setdefault(h.name, (decl.name, h))  # a shared Hyper keeps its first family's name
    return decl


def add_algo(family: str, algo: str, needs_target_net: bool) -> None:
    """One more `--algo` name trained by `family` (the DQN family's `register_td_target`)."""
    if algo in FAMILY_OF:
        raise ValueError(f"an algorithm named {algo!r} is already registered")
    DECLARED[family].algos[algo] = bool(needs_target_net)
    FAMILY_OF[algo] = family


def of(algo: str) -> Declaration:
    """The declaration of the family that trains `--algo algo` (ConfigError if none does)."""
    if algo not in FAMILY_OF:
        raise ConfigError(f"--algo must be one of {', '.join(FAMILY_OF)}, got {algo!r}")
    return DECLARED[FAMILY_OF[algo]]


def needs_target_net(algo: str) -> bool:
    return of(algo).algos[algo]


def hypers_of(algo: str) -> tuple:
    """The names of the hyperparameters of the family that trains `algo` (none for an unknown name)."""
    return tuple(h.name for h in DECLARED[FAMILY_OF[algo]].hypers) if algo in FAMILY_OF else ()


def hyper_default(name: str):
    return HYPERS[name][1].default


def static_key(config) -> tuple:
    """What splits programs beyond the shape fields: the family and its static hyperparameters."""
    decl = of(config.algo)
    return (decl.name,) + tuple((h.name, getattr(config, h.name)) for h in decl.hypers if h.kind == "static")


def check(config) -> None:
    """A config's family rules: its options belong to its family, each value is valid, and the
    family refuses none of its flags. Raises ConfigError in one line."""
    decl = of(config.algo)
    for name, value in config.algo_options:
        family, h = HYPERS[name]
        flag = "--" + name.replace("_", "-")
        if h not in decl.hypers:
            raise ConfigError(f"{flag} is a hyperparameter of {family}, not of --algo {config.algo}")
        if h.choices and value not in h.choices:
            raise ConfigError(f"{flag} must be one of {', '.join(map(str, h.choices))}, got {value!r}")
        problem = h.check(value)
        if problem:
            raise ConfigError(f"{flag} {problem}")
    reason = decl.refuse(config)
    if reason:
        raise ConfigError(reason)


def import_modules(names) -> None:
    """Import each of `names` (`--import`: a user's module that registers its family with
    jaxlander.register_algorithm), from sys.path and the working directory (appended, so a local
    file never shadows an installed package). ConfigError in one line if one fails."""
    for name in names:
        if not (isinstance(name, str) and name and all(p.isidentifier() for p in name.split("."))):
            raise ConfigError(f"--import takes a module name such as mypackage.algos, got {name!r}")
        if name in sys.modules:
            continue
        if os.getcwd() not in sys.path and "" not in sys.path:
            sys.path.append(os.getcwd())
        try:
            importlib.import_module(name)
        except ConfigError as exc:
            raise ConfigError(f"--import {name}: {exc}") from None
        except ModuleNotFoundError as exc:
            if exc.name and name.split(".")[0] != exc.name.split(".")[0]:  # the module is there; what it imports is not
                raise ConfigError(f"cannot import {name!r} (--import): {exc}") from None
            raise ConfigError(
                f"cannot import {name!r} (--import): no module named {exc.name!r} in the working directory "
                f"({os.getcwd()}) or on PYTHONPATH"
            ) from None
        except Exception as exc:  # noqa: BLE001 - the user's module raised while importing
            text = " ".join(str(exc).split())
            raise ConfigError(f"cannot import {name!r} (--import): it raised {type(exc).__name__}: {text}") from None


def unrecorded_import(config) -> str | None:
    """A one-line warning where `config` trains an algo of a family registered from a module
    that `config.imports` does not name (another process, a resume or `evaluate`, would not
    know the algo), else None."""
    algos = [dict(v).get("algo", config.algo) for v in config.variants] or [config.algo]
    for algo in dict.fromkeys(algos):
        module = of(algo).implementation
        if module.startswith("jaxlander.") or module in config.imports:
            continue
        if module == "__main__":
            return (
                f"--algo {algo} is registered in __main__ (a script or a notebook), which no other process "
                f"can import: a resume or `jaxlander evaluate` of this run will not know it; register it "
                f"in a module and name that module in imports"
            )
        return (
            f"--algo {algo} is registered by module {module}, which the config's imports do not name: "
            f"a resume or `jaxlander evaluate` of this run will not know it; add imports=({module!r},)"
        )
    return None


def check_given(config, names) -> None:
    """Refuse (ConfigError, one line) a Config field of `names`, given explicitly, that does not
    apply to the family of one of `config`'s agents (Declaration.refuse_flag)."""
    for member in [config.replace(variants=(), **dict(v)) for v in config.variants] or [config]:
        decl = of(member.algo)
        for name in names:
            reason = decl.refuse_flag(name, member)
            if reason:
                raise ConfigError(reason)


def _load_built_in() -> None:
    for module in BUILT_IN:
        declare(importlib.import_module(f"jaxlander.config.families.{module}").DECLARATION)


_load_built_in()
