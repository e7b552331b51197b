"""The command line's flags: the parser (cli/args.py turns what it parses into a Config, an
Execution and a launcher).

Every Config field is a flat flag of its own name. `--preset` picks the starting values; flags
given explicitly override them; `--config FILE` sits between the two. Nothing here imports JAX.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing

from jaxlander import __version__
from jaxlander.cli import bench as bench_flags
from jaxlander.config import (
    PRESET_NAMES,
    VARIABLE_FIELDS,
    Config,
    Execution,
    families,
    field_docs,
    preset,
)
from jaxlander.config.execution import DEFAULTS, RUN_FIELDS
from jaxlander.config.space import PRUNERS, SAMPLERS
from jaxlander.errors import UsageError
from jaxlander.runtime.tracking import TRACKERS
from jaxlander.study.options import COMPILE_TIMEOUT_S, LAUNCHERS, STALL_TIMEOUT_S

DEFAULT_VIDEO_EVERY = 100
SHARD_FLAGS = (
    "shards",
    "shard",
    "merge",
    "launcher",
    "ray_address",
    "cpus_per_shard",
    "gpus_per_shard",
    "retries",
    "stall_timeout",
    "compile_timeout",
)
LAUNCHER_ONLY = ("launcher", "ray_address", "gpus_per_shard", "retries", "stall_timeout", "compile_timeout")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of usage + message
        raise UsageError(message)


def flag_of(name: str) -> str:
    return "--" + name.replace("_", "-")


def _bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _optional(kind):
    def parse(text: str):
        return None if text.lower() in ("none", "null", "") else kind(text)

    parse.__name__ = kind.__name__
    return parse


def seed_list(values) -> tuple:
    """Seeds given as numbers or inclusive ranges: `0 1 2`, `0-9`."""
    seeds = []
    for v in values:
        if "-" in v.strip("-"):
            lo, hi = v.split("-", 1)
            seeds.extend(range(int(lo), int(hi) + 1))
        else:
            seeds.append(int(v))
    return tuple(seeds)


def _add_execution_flags(parser: argparse.ArgumentParser) -> None:
    """The run-layout fields of Execution, each a flag of its own name (help: its docstring); not
    given, a new run takes DEFAULTS and a resume the run's own."""
    parser = parser.add_argument_group("how it runs (never changes a result; --resume may change it)")
    docs = field_docs(Execution)
    for name in RUN_FIELDS:
        kind, default = type(DEFAULTS[name]), DEFAULTS[name]
        kw = dict(
            dest=name,
            default=None,
            help=f"{docs[name]} (default {default}; on --resume the run's own; never changes a result)",
        )
        if kind is bool:
            parser.add_argument(flag_of(name), action=argparse.BooleanOptionalAction, **kw)
        else:
            parser.add_argument(flag_of(name), type=kind, metavar=kind.__name__.upper(), **kw)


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


def _add_config_flags(parser: argparse.ArgumentParser) -> None:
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


COMPILE_CACHE_HELP = (
    "do not use JAX's persistent compilation cache (by default on, in $JAX_COMPILATION_CACHE_DIR "
    "or ~/.cache/jaxlander/xla/<cpu>; it loads compiled programs instead of compiling them "
    "and never changes a result)"
)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="jaxlander", description="Fast functional DQN / Double DQN for Gymnasium envs.")
    parser.add_argument("--version", action="version", version=f"jaxlander {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    _add_train_parser(sub)
    _add_evaluate_parser(sub)
    _add_export_parser(sub)
    _add_tune_parser(sub)
    _add_plot_parser(sub)
    bench_flags.add_parser(sub)
    return parser


def _add_train_parser(sub) -> None:
    """`jaxlander train`: every Config field, the run, how it runs, tracking, videos and studies."""
    tr = sub.add_parser(
        "train",
        help="train agents (one per seed) and write a run directory",
        description="Train agents (one per seed, and per grid point) as one vmapped program and "
        "write a run directory. Each flag not given takes the preset's value.",
    )
    run = tr.add_argument_group("the run")
    run.add_argument("--preset", choices=PRESET_NAMES, default=None, help="starting hyperparameters (default fast)")
    run.add_argument("--out", default=None, help="run directory to create (default runs/<time>)")
    run.add_argument(
        "--resume",
        default=None,
        metavar="RUN_DIR",
        help="continue RUN_DIR from its newest good checkpoint, exactly as if never stopped; "
        "config flags, if given, must match the run's",
    )
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument(
        "--learners",
        type=int,
        default=None,
        metavar="K",
        help="train the population as K learner processes of balanced chunks, run side by side "
        "on the cores, in one run directory (default: one per 5 agents, fewer per program for "
        "agents of over 4 envs, whatever the core count, so results do not depend on it; "
        'docs/guide/scaling.md, "Scaling up"). '
        "1: one program, as jaxlander.train runs it (agents of several programs, --algo dqn c51: "
        "one learner per program, run one after another)",
    )
    how = tr.add_argument_group("how it runs (never changes a result; --resume may change it)")
    how.add_argument(
        "--no-pin-cpu",
        action="store_true",
        help="do not run the (serial) training loop on one CPU core; pinning is skipped anyway "
        "with --async-envs or --overlap",
    )
    how.add_argument("--no-compile-cache", action="store_true", help=COMPILE_CACHE_HELP)
    how.add_argument(
        "--no-env-worker",
        action="store_true",
        help="step the envs in this process. By default, on an x86-64 machine with 2 or more "
        "cores, they step in a worker process on another core, handed over through shared "
        "memory (both cores busy; same results, faster)",
    )
    run.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="read config fields from FILE (.toml, .yaml or .json; a run's config.json too; zoo:ENV_ID for the "
        "packaged zoo's tuned file of that env); "
        "it overrides the preset, explicit flags override it; lists make a grid",
    )
    run.add_argument("--print-config", action="store_true", help="print the resolved config as TOML and exit")
    track = tr.add_argument_group("tracking")
    track.add_argument(
        "--track",
        action="extend",
        nargs="+",
        choices=TRACKERS,
        default=[],
        help="also log to TensorBoard (RUN_DIR/tb) and/or W&B; kept for --resume "
        "(needs pip install 'jaxlander[track]')",
    )
    track.add_argument("--wandb-project", default=None, help="W&B project (with --track wandb)")
    track.add_argument("--wandb-entity", default=None, help="W&B entity (with --track wandb)")
    _add_video_flags(tr)
    _add_study_flags(tr)
    _add_execution_flags(tr)
    _add_config_flags(tr)


def _add_evaluate_parser(sub) -> None:
    ev = sub.add_parser(
        "evaluate",
        help="evaluate a run's final agents; prints JSON",
        description="Play each agent of RUN_DIR greedily (or ε-greedily) and print the returns' "
        "mean, std, min and max as JSON, over all agents and per agent.",
    )
    ev.add_argument("run_dir", metavar="RUN_DIR", help="a run directory (or a sharded study) of jaxlander train")
    ev.add_argument("--episodes", type=int, default=100, help="episodes per agent (default 100)")
    ev.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seeds the start states (the same for every agent) and ε-greedy actions (default 0)",
    )
    ev.add_argument("--epsilon", type=float, default=0.0, help="ε-greedy evaluation (default greedy)")
    ev.add_argument(
        "--params",
        choices=("best", "final"),
        default=None,
        help="the best params of the evaluations during training, or the final ones "
        "(default: best where an agent has them)",
    )
    ev.add_argument("--video", default=None, metavar="FILE.mp4", help="also render one episode of agent 0")
    ev.add_argument("--no-compile-cache", action="store_true", help=COMPILE_CACHE_HELP)


def _add_export_parser(sub) -> None:
    ex = sub.add_parser(
        "export",
        help="one trained agent as a small directory: params by layer (.npz), config, model card",
        description="Write agent AGENT of RUN_DIR to the new directory "
        "OUT: params.npz (its params only, named by layer), config.json, policy.json and a model card "
        "README.md. jaxlander.load_policy(OUT) reads it; numpy alone can too.",
    )
    ex.add_argument("run_dir", metavar="RUN_DIR")
    ex.add_argument("out", metavar="OUT")
    ex.add_argument("--agent", type=int, default=0, help="the agent (population index; default 0)")
    ex.add_argument(
        "--params",
        choices=("best", "final"),
        default=None,
        help="best or final params (default: best where the agent has them)",
    )


def _add_plot_parser(sub) -> None:
    pl = sub.add_parser(
        "plot",
        help="plot episode returns of runs (report Figures 2-4), or over seeds (--aggregate)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    pl.add_argument("run_dirs", nargs="+", help="run directories (a study's merged directory too)")
    pl.add_argument("--out", required=True, metavar="FIG.png", help="the figure to write")
    agg = pl.add_argument_group("over seeds (--aggregate; needs pip install 'jaxlander[experiments]')")
    agg.add_argument(
        "--aggregate",
        action="store_true",
        help="one curve per configuration (the agents that differ only by seed): the IQM or median "
        "over seeds of the moving average with a 95%% stratified-bootstrap band (rliable); "
        "the values also go to FIG.csv",
    )
    agg.add_argument("--stat", choices=("iqm", "median"), default="iqm", help="the statistic over seeds")
    agg.add_argument(
        "--x",
        dest="axis",
        choices=("steps", "episodes"),
        default="steps",
        help="the x axis: each agent's env steps, or its episodes",
    )
    agg.add_argument("--window", type=int, default=100, help="episodes in the moving average")
    agg.add_argument("--points", type=int, default=50, help="x values the curve is computed at")
    agg.add_argument("--reps", type=int, default=2000, help="bootstrap draws of the band")


def _add_tune_parser(sub) -> None:
    """`jaxlander tune`: Optuna trials as the slots of one --max-live population (api/tune.py)."""
    tu = sub.add_parser(
        "tune",
        help="tune hyperparameters with Optuna: the trials train together as one vmapped "
        "population (needs pip install 'jaxlander[tune]')",
        description="Search SPACE with Optuna (TPE and a median pruner by default). The trials are "
        "the agents of one vmapped population: --max-live of them train at once, each "
        "free slot asks for the next trial, each evaluation during training reports "
        "its score, a pruned trial frees its slot, and a finished one is told its best "
        "evaluation score. Writes a run directory plus optuna.db, trials.csv, best.toml "
        "and plots. Flags not given take the preset's values, as in train.",
    )
    run = tu.add_argument_group("the tune")
    run.add_argument(
        "--space",
        default=None,
        metavar="SPACE.toml",
        help="the searched fields, a table each: type (float, int, categorical; log_uniform is a "
        "float with log = true), low, high, log, step or choices",
    )
    run.add_argument("--trials", type=int, default=None, help="the trial budget (default 16)")
    run.add_argument(
        "--group-trials",
        type=int,
        default=None,
        metavar="M",
        help="with shape fields in SPACE (hidden, batch_size, buffer_size, num_envs, ...): trials per "
        "shape group (default --max-live). The groups run one after the other, each one "
        "population: its first trial picks the shape from the whole space, the rest search the "
        "per-agent fields at that shape",
    )
    run.add_argument("--sampler", choices=SAMPLERS, default="tpe", help="Optuna's sampler (default tpe)")
    run.add_argument(
        "--startup-trials", type=int, default=10, help="random trials before TPE models the history (default 10)"
    )
    run.add_argument(
        "--pruner",
        choices=PRUNERS,
        default="median",
        help="Optuna's pruner, judging each evaluation's score (default median: after 5 completed "
        "trials, from a third of --total-steps on)",
    )
    run.add_argument(
        "--storage", default=None, metavar="URL", help="an Optuna storage URL (default sqlite:///OUT/optuna.db)"
    )
    run.add_argument("--preset", choices=PRESET_NAMES, default=None, help="starting hyperparameters (default fast)")
    run.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="the base experiment (.toml, .yaml or .json), as train's --config",
    )
    run.add_argument("--out", default=None, help="tune directory to create (default runs/tune-<time>)")
    run.add_argument(
        "--resume",
        default=None,
        metavar="TUNE_DIR",
        help="continue TUNE_DIR's study exactly, from its newest good checkpoint",
    )
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    how = tu.add_argument_group("how it runs (never changes a result)")
    how.add_argument("--no-pin-cpu", action="store_true", help="do not pin the training loop to one core")
    how.add_argument("--no-compile-cache", action="store_true", help=COMPILE_CACHE_HELP)
    how.add_argument("--no-env-worker", action="store_true", help="step the envs in this process")
    track = tu.add_argument_group("tracking")
    track.add_argument(
        "--track",
        action="extend",
        nargs="+",
        choices=TRACKERS,
        default=[],
        help="also log to TensorBoard (TUNE_DIR/tb) and/or W&B (needs pip install 'jaxlander[track]')",
    )
    track.add_argument("--wandb-project", default=None, help="W&B project (with --track wandb)")
    track.add_argument("--wandb-entity", default=None, help="W&B entity (with --track wandb)")
    _add_execution_flags(tu)
    _add_config_flags(tu)


def _add_video_flags(parser) -> None:
    """The train command's video flags (api/video.py records them)."""
    parser = parser.add_argument_group("videos during training")
    parser.add_argument(
        "--capture-video",
        action="store_true",
        help="record a greedy episode on a separate render env every --video-every episodes "
        "of each --video-agents agent, to RUN_DIR/videos/agent<a>-ep<k>.mp4 "
        "(needs pip install 'jaxlander[video]')",
    )
    parser.add_argument(
        "--video-every",
        type=int,
        default=None,
        metavar="N",
        help=f"episodes between videos (default {DEFAULT_VIDEO_EVERY})",
    )
    parser.add_argument(
        "--video-agents",
        type=int,
        nargs="+",
        default=None,
        metavar="A",
        help="the agents (population indices) to film (default 0)",
    )


def _add_study_flags(parser) -> None:
    """The study flags of `jaxlander train`."""
    parser = parser.add_argument_group("studies: shards of a population, on the local machine, Ray or SLURM")
    parser.add_argument(
        "--shards",
        type=int,
        default=None,
        metavar="N",
        help="split the agents (seeds x grid) into N populations, each its own run directory "
        "OUT/shards/<i>/, run by --launcher; merged into OUT when all are done",
    )
    parser.add_argument(
        "--shard",
        default=None,
        metavar="I/N",
        help="run shard I of N (from 0) in this process, e.g. as a SLURM array task; it "
        "continues the shard if it has started already",
    )
    parser.add_argument(
        "--launcher",
        choices=LAUNCHERS,
        default=None,
        help="where --shards run: local processes (default) or Ray tasks (pip install 'jaxlander[ray]')",
    )
    parser.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="the Ray cluster (default $RAY_ADDRESS; neither: a local Ray starts)",
    )
    parser.add_argument(
        "--cpus-per-shard",
        type=int,
        default=None,
        metavar="K",
        help="cores each shard claims and runs on (local default: the local machine's cores / "
        "shards, a local Ray too; on a Ray cluster: 1 + --env-workers, or 2)",
    )
    parser.add_argument(
        "--gpus-per-shard", type=float, default=None, metavar="G", help="GPUs (or a fraction) each Ray task asks for"
    )
    parser.add_argument(
        "--retries",
        "--max-retries",
        dest="retries",
        type=int,
        default=None,
        metavar="R",
        help="times a shard that dies or stalls is restarted from its newest checkpoint (default 3); "
        "after them the study stops (exit 1), the other shards' work kept, for --resume",
    )
    parser.add_argument(
        "--stall-timeout",
        type=float,
        default=None,
        metavar="S",
        help=f"the watchdog: a shard silent for S seconds (no heartbeat; outside a compile) is "
        f"killed, its stacks written to OUT/launch/<i>.log, and restarted like one that "
        f"died (default {STALL_TIMEOUT_S:g}; inf: never)",
    )
    parser.add_argument(
        "--compile-timeout",
        type=float,
        default=None,
        metavar="S",
        help=f"the watchdog's budget for one XLA compile of a shard (default {COMPILE_TIMEOUT_S:g})",
    )
    parser.add_argument(
        "--merge",
        default=None,
        metavar="OUT",
        help="merge the finished shards of study OUT into OUT's logs and summary.json",
    )
