"""The command line's flags: the parser (cli/args.py turns what it parses into a Config, an
Execution and a launcher), its commands and how each runs; the experiment's flags are
cli/config_flags.py's, the study and video flags cli/study_flags.py's.

Every Config field is a flat flag of its own name. `--preset` picks the starting values; flags
given explicitly override them; `--config FILE` sits between the two. Nothing here imports JAX.
"""

from __future__ import annotations

import argparse

from jaxlander import __version__
from jaxlander.cli import bench as bench_flags
from jaxlander.cli.config_flags import add_config_flags, flag_of
from jaxlander.cli.study_flags import add_study_flags, add_video_flags
from jaxlander.config import PRESET_NAMES, Execution, field_docs
from jaxlander.config.execution import DEFAULTS, RUN_FIELDS
from jaxlander.config.space import PRUNERS, SAMPLERS
from jaxlander.errors import UsageError
from jaxlander.runtime.tracking import TRACKERS


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of usage + message
        raise UsageError(message)


def _bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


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
    resume = "continue RUN_DIR from its newest good checkpoint, exactly as if never stopped; config flags, if given, "
    run.add_argument("--resume", default=None, metavar="RUN_DIR", help=resume + "must match the run's")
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
        "--env-worker",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="step the envs in a worker process on another core (x86-64, 2+ cores), or with --no-env-worker "
        "in this process. Neither: the placement rule decides from the env, the sub-envs per agent, the "
        "agents in a learner and its cores (summary.json's placement says what and why). Same results",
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
    _add_tracking_flags(tr, "RUN_DIR", "; kept for --resume")
    add_video_flags(tr)
    add_study_flags(tr)
    _add_execution_flags(tr)
    add_config_flags(tr)


def _add_search_flags(run) -> None:
    """The tune's search: the trial budget, shape groups, Optuna's sampler, pruner and storage."""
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


def _add_tracking_flags(parser, run_dir: str, note: str = "") -> None:
    """--track (TensorBoard into `run_dir`/tb, W&B; `note` ends what it says) and W&B's project and entity."""
    track = parser.add_argument_group("tracking")
    track.add_argument(
        "--track",
        action="extend",
        nargs="+",
        choices=TRACKERS,
        default=[],
        help=f"also log to TensorBoard ({run_dir}/tb) and/or W&B{note} (needs pip install 'jaxlander[track]')",
    )
    track.add_argument("--wandb-project", default=None, help="W&B project (with --track wandb)")
    track.add_argument("--wandb-entity", default=None, help="W&B entity (with --track wandb)")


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
    _add_search_flags(run)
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
    how.add_argument(
        "--env-worker",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="step the envs in a worker process on another core, or not (default: the placement rule, as in train)",
    )
    _add_tracking_flags(tu, "TUNE_DIR")
    _add_execution_flags(tu)
    add_config_flags(tu)
