"""The experiment's flags: every Config field a flat flag of its own name (its help: the field's
docstring, its default the presets'), grouped as a reader looks for them, and each algorithm
family's own hyperparameters (config/families), a flag each in a group per family. Nothing here
imports JAX.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing

from jaxlander.config import VARIABLE_FIELDS, Config, families, field_docs, preset


def flag_of(name: str) -> str:
    return "--" + name.replace("_", "-")


def _optional(kind):
    def parse(text: str):
        return None if text.lower() in ("none", "null", "") else kind(text)

    parse.__name__ = kind.__name__
    return parse


# The Config flags of `train --help`, grouped as a reader looks for them; a field not listed is "other".
CONFIG_GROUPS = {
    "environment": ("env_id", "env_imports", "env_kwargs", "env_fn", "num_envs"),
    "algorithm and network": (
        "imports",
        "algo",
        "target_update",
        "target_period",
        "tau",
        "loss",
        "lr",
        "gamma",
        "hidden",
        "dueling",
        "n_step",
        "max_grad_norm",
        "precision",
    ),
    "replay and updates": (
        "batch_size",
        "buffer_size",
        "learning_starts",
        "updates_per_step",
        "overlap",
        "prioritized",
        "per_alpha",
        "per_beta",
        "per_beta_steps",
        "per_eps",
    ),
    "exploration": ("eps_schedule", "eps_start", "eps_min", "eps_decay", "eps_decay_unit", "eps_decay_steps"),
    "agents, stopping and evaluation": (
        "seeds",
        "max_live",
        "total_steps",
        "max_episodes",
        "stop_when_solved",
        "solved_threshold",
        "solved_by",
        "eval_every",
        "eval_starts",
        "eval_during_episodes",
        "eval_lcb_z",
        "eval_episodes",
        "params",
        "log_every",
    ),
}


def _shown(value) -> str:
    if value is None:
        return "unset"
    if isinstance(value, tuple):
        return " ".join(str(v) for v in value) or "none"
    return (
        f"{value:,}" if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10_000 else str(value)
    )


def _default_text(name: str) -> str:
    """` (default X)`, or ` (default X; --preset report: Y)` where the presets differ."""
    fast, report = getattr(preset("fast"), name), getattr(preset("report"), name)
    text = f"default {_shown(fast)}" + (f"; --preset report: {_shown(report)}" if report != fast else "")
    return f" ({text})".replace("%", "%%")


def add_config_flags(parser: argparse.ArgumentParser) -> None:
    """Every Config field a flag of its own name, grouped as CONFIG_GROUPS says, then each family's."""
    top = parser
    docs = field_docs()
    hints = typing.get_type_hints(Config)
    groups = {name: parser.add_argument_group(f"experiment: {name}") for name in CONFIG_GROUPS}
    other = parser.add_argument_group("experiment: other")
    group_of = {f: groups[g] for g, fields in CONFIG_GROUPS.items() for f in fields}
    for f in dataclasses.fields(Config):
        if f.name in ("preset", "variants", "agent_subset", "algo_options"):  # agent_subset: set by --shards
            continue  # algo_options: each family's hyperparameters are flags of their own (below)
        hint = hints[f.name]
        help_text = docs.get(f.name, "").replace("%", "%%") + _default_text(f.name)
        if f.name == "algo":
            help_text += " " + _families_text()
        kw = dict(dest=f.name, default=argparse.SUPPRESS, help=help_text)
        parser = group_of.get(f.name, other)
        if f.name == "env_imports":  # one module a flag, repeatable: --env-import a --env-import b
            parser.add_argument("--env-import", action="append", metavar="MODULE", **kw)
            continue
        if f.name == "imports":  # likewise: --import a --import b
            parser.add_argument("--import", action="append", metavar="MODULE", **kw)
            continue
        if f.name == "env_kwargs":
            parser.add_argument("--env-kwargs", metavar="JSON", **kw)
            continue
        if f.name in VARIABLE_FIELDS:  # several values train a grid
            kw.update(nargs="+", help=help_text + " Several values: one agent per combination (a grid).")
        origin, args = typing.get_origin(hint), typing.get_args(hint)
        if hint is bool:
            parser.add_argument(flag_of(f.name), action=argparse.BooleanOptionalAction, **kw)
        elif origin is typing.Literal:
            parser.add_argument(flag_of(f.name), choices=args, **kw)
        elif origin is tuple:
            parser.add_argument(flag_of(f.name), nargs="+", metavar="N", **kw)
        elif origin is typing.Union:  # Optional[x]
            inner = next(a for a in args if a is not type(None))
            parser.add_argument(flag_of(f.name), type=_optional(inner), metavar=inner.__name__.upper(), **kw)
        else:
            parser.add_argument(flag_of(f.name), type=hint, metavar=hint.__name__.upper(), **kw)
    _add_family_flags(top)


def _families_text() -> str:
    """What each family trains, for --algo's help (with what --preset means for it)."""
    lines = [f"{'/'.join(d.algos)}: {d.summary}" for d in families.DECLARED.values() if d.summary]
    mixing = (
        " Several names train side by side: agents of one family that differ only in per-agent "
        "hyperparameters (dqn double_dqn, or c51 with several --v-min) share one program; agents of "
        "other families, static hyperparameters (atoms, quantiles, noisy) or shape fields (c51 "
        "rainbow: PER, n-step, dueling) train as programs of their own, each as learners of its own "
        'in one run directory (docs/guide/algorithms.md, "Mixing families")'
    )
    return ("Families: " + "; ".join(lines) + "." + mixing + ".").replace("%", "%%")


def _add_family_flags(parser: argparse.ArgumentParser) -> None:
    """Each family's own hyperparameters (config/families), a flag each, in a group per family: a
    per-agent one takes several values (a grid), a static one (a shape: atoms, noisy) one."""
    seen = set()
    for decl in families.DECLARED.values():
        hypers = [h for h in decl.hypers if h.name not in seen]
        if not hypers:
            continue
        group = parser.add_argument_group(
            f"experiment: {decl.name} (--algo {' '.join(decl.algos)})", decl.summary or None
        )
        for h in hypers:
            seen.add(h.name)
            text = f"{h.help} (default {_shown(h.default)}"
            own = [d.name for d in families.DECLARED.values() if h in d.hypers]
            text += f"; for {', '.join(own)})" if len(own) > 1 else ")"
            kw = dict(dest=h.name, default=argparse.SUPPRESS, help=text.replace("%", "%%"))
            if h.kind == "per_agent":
                kw.update(nargs="+", help=kw["help"] + " Several values: one agent per value (a grid).")
            if h.type is bool or (h.type is families.bool_flag and h.kind == "static"):
                group.add_argument(flag_of(h.name), action=argparse.BooleanOptionalAction, **kw)
            else:
                metavar = "BOOL" if h.type is families.bool_flag else getattr(h.type, "__name__", "X").upper()
                group.add_argument(flag_of(h.name), type=h.type, metavar=metavar, choices=h.choices or None, **kw)
