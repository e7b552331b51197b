"""How a run's env is made: an id (`CartPole-v1`, or gymnasium's `module:Id`), the modules to import
first (`--env-import`), the constructor's kwargs (`--env-kwargs`) or a function that makes it
(`--env-fn module:function`, or `train(config, env_fn=callable)`).

The recipe lives in the Config: the env decides a run's numbers, so a resume, `evaluate` and
`load_policy` rebuild exactly it from config.json. It stores names (importable modules and
functions) and JSON kwargs, never a callable, so another process (an env worker, a later
`evaluate`) can import it again; a callable given to `train` is kept under its `module:qualname`
in this process. Imports look on `sys.path` with the working directory appended (the console
script's `sys.path` lacks it; appended, so a local file never shadows an installed package)."""

from __future__ import annotations

import importlib
import json
import os
import sys
import warnings
from dataclasses import dataclass
from typing import Callable

import gymnasium as gym

from jaxlander.errors import EnvError

_CALLABLES: dict[str, Callable] = {}  # env_fn name -> the callable given to train() in this process


def fn_name(fn: Callable) -> str:
    """`module:qualname` of a callable: the name a recipe stores for it."""
    return f"{getattr(fn, '__module__', None) or '__main__'}:{getattr(fn, '__qualname__', type(fn).__name__)}"


def register_fn(fn: Callable) -> str:
    """Keep `fn` for this process under its name (fn_name) and return that name."""
    if not callable(fn):
        raise EnvError(f"env_fn must be a callable that returns a gymnasium.Env, got {type(fn).__name__}")
    name = fn_name(fn)
    _CALLABLES[name] = fn
    return name


def _on_path() -> None:
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.append(cwd)


def import_module(name: str, what: str):
    """Import a user module (the working directory on the path); EnvError in one line if it fails."""
    _on_path()
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name and name.split(".")[0] != exc.name.split(".")[0]:  # the module is there; what it imports is not
            raise EnvError(f"cannot import {name!r} ({what}): {exc}") from None
        raise EnvError(
            f"cannot import {name!r} ({what}): no module named {exc.name!r} in the working directory "
            f"({os.getcwd()}) or on PYTHONPATH"
        ) from None
    except Exception as exc:  # noqa: BLE001 - the user's module raised while importing
        raise EnvError(
            f"cannot import {name!r} ({what}): it raised {type(exc).__name__}: {' '.join(str(exc).split())}"
        ) from None


def resolve_fn(name: str) -> Callable:
    """The callable named `module:qualname`: the one given to train() in this process, else imported."""
    if name in _CALLABLES:
        return _CALLABLES[name]
    module, sep, qualname = name.partition(":")
    if not sep or not module or not qualname:
        raise EnvError(f"--env-fn must be MODULE:FUNCTION, got {name!r}")
    obj = import_module(module, "--env-fn")
    for part in qualname.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            hint = (
                " (a function defined in a script or a notebook: pass env_fn= to resume again)"
                if module == "__main__" or "<" in qualname
                else ""
            )
            raise EnvError(f"cannot find the env function {name!r} (--env-fn){hint}")
    if not callable(obj):
        raise EnvError(f"--env-fn {name!r} is not callable")
    return obj


@dataclass(frozen=True)
class EnvRecipe:
    """What makes a run's env; picklable (names and JSON only), so env workers rebuild it."""

    env_id: str
    kwargs: str = "{}"
    """The constructor's keyword arguments as a JSON object."""
    imports: tuple = ()
    fn: str | None = None
    """`module:qualname` of a function returning the env; None: gym.make(env_id)."""

    @classmethod
    def of(cls, config) -> "EnvRecipe":
        """The recipe of a Config (its env_id, env_kwargs, env_imports and env_fn)."""
        return cls(
            config.env_id,
            getattr(config, "env_kwargs", "{}"),
            tuple(getattr(config, "env_imports", ())),
            getattr(config, "env_fn", None),
        )

    @property
    def make_kwargs(self) -> dict:
        return json.loads(self.kwargs)

    def prepare(self) -> None:
        """Import what the env needs (--env-import, the module of `module:Id`); EnvError in one line."""
        for name in self.imports:
            import_module(name, "--env-import")
        if self.fn is None and ":" in self.env_id:
            import_module(self.env_id.split(":", 1)[0], f"--env-id {self.env_id}")

    def make(self, **extra) -> gym.Env:
        """One env (`extra`: kwargs such as render_mode, added to the recipe's)."""
        self.prepare()
        kwargs = {**self.make_kwargs, **extra}
        if self.fn is not None:
            env = resolve_fn(self.fn)(**kwargs)
            if not isinstance(env, gym.Env):
                raise EnvError(f"--env-fn {self.fn} returned a {type(env).__name__}, not a gymnasium.Env")
            return env
        return gym.make(self.env_id, **kwargs)

    def checked_make(self, **extra) -> gym.Env:
        """`make`, with any failure as one EnvError line (and a hint for an id gymnasium does not know)."""
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return self.make(**extra)
        except EnvError:
            raise
        except Exception as exc:  # noqa: BLE001 - gymnasium raises several error types for unknown or broken ids
            text = " ".join(str(exc).split()) or type(exc).__name__
            hint = ""
            if self.fn is None and ("doesn't exist" in text or "No registered env" in text) and not self.imports:
                hint = (
                    f"; an env registered in a module of yours needs --env-import MODULE "
                    f"(or --env-id MODULE:{self.env_id})"
                )
            what = f"--env-fn {self.fn}" if self.fn is not None else repr(self.env_id)
            raise EnvError(f"cannot make env {what}: {text}{hint}") from None
