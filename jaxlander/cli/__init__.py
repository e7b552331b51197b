"""`jaxlander train | evaluate | plot`.

Every Config field is a flat flag of its own name. `--preset` picks the starting values; flags given
explicitly override them. Bad input ends with one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import tempfile
import time
import typing
from pathlib import Path

from jaxlander.study import launch
from jaxlander.config.experiment import PRESET_NAMES, VARIABLE_FIELDS, Config, ConfigError, field_docs, grid, preset, validate
from jaxlander.api import video
from jaxlander.runtime.runlog import print_summary
from jaxlander.runtime.tracking import TRACKERS, Tracking, TrackingError
from jaxlander.errors import UsageError

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of usage + message
        raise UsageError(message)


def _flag(name: str) -> str:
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


def _seed_list(values) -> tuple:
    """Seeds given as numbers or inclusive ranges: `0 1 2`, `0-9`."""
    seeds = []
    for v in values:
        if "-" in v.strip("-"):
            lo, hi = v.split("-", 1)
            seeds.extend(range(int(lo), int(hi) + 1))
        else:
            seeds.append(int(v))
    return tuple(seeds)


def _add_config_flags(parser: argparse.ArgumentParser) -> None:
    docs = field_docs()
    hints = typing.get_type_hints(Config)
    for f in dataclasses.fields(Config):
        if f.name in ("preset", "variants", "agent_subset"):  # agent_subset: set by --shards / --shard
            continue
        hint = hints[f.name]
        help_text = docs.get(f.name, "")
        kw = dict(dest=f.name, default=argparse.SUPPRESS, help=help_text)
        if f.name in VARIABLE_FIELDS:  # several values train a grid
            kw.update(nargs="+", help=help_text + " Several values: one agent per combination (a grid).")
        origin, args = typing.get_origin(hint), typing.get_args(hint)
        if hint is bool:
            parser.add_argument(_flag(f.name), action=argparse.BooleanOptionalAction, **kw)
        elif origin is typing.Literal:
            parser.add_argument(_flag(f.name), choices=args, **kw)
        elif origin is tuple:
            parser.add_argument(_flag(f.name), nargs="+", metavar="N", **kw)
        elif origin is typing.Union:  # Optional[x]
            inner = next(a for a in args if a is not type(None))
            parser.add_argument(_flag(f.name), type=_optional(inner), metavar=inner.__name__.upper(), **kw)
        else:
            parser.add_argument(_flag(f.name), type=hint, metavar=hint.__name__.upper(), **kw)


COMPILE_CACHE_HELP = ("do not use JAX's persistent compilation cache (by default on, in $JAX_COMPILATION_CACHE_DIR "
                      "or ~/.cache/jaxlander/xla/<cpu>; it loads compiled programs instead of compiling them "
                      "and never changes a result)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="jaxlander", description="Fast functional DQN / Double DQN for Gymnasium envs.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    tr = sub.add_parser("train", help="train agents (one per seed) and write a run directory")
    tr.add_argument("--preset", choices=PRESET_NAMES, default=None, help="starting hyperparameters (default fast)")
    tr.add_argument("--out", default=None, help="run directory to create (default runs/<time>)")
    tr.add_argument("--resume", default=None, metavar="RUN_DIR",
                    help="continue RUN_DIR from its newest good checkpoint, exactly as if never stopped; "
                         "config flags, if given, must match the run's")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    tr.add_argument("--no-pin-cpu", action="store_true",
                    help="do not run the (serial) training loop on one CPU core; pinning is skipped anyway "
                         "with --async-envs or --overlap")
    tr.add_argument("--no-compile-cache", action="store_true", help=COMPILE_CACHE_HELP)
    tr.add_argument("--no-env-worker", action="store_true",
                    help="step the envs in this process. By default, on an x86-64 machine with 2 or more "
                         "cores, they step in a worker process on another core, handed over through shared "
                         "memory (both cores busy; same results, faster)")
    tr.add_argument("--config", default=None, metavar="FILE",
                    help="read config fields from FILE (.toml, .yaml or .json; a run's config.json too); "
                         "it overrides the preset, explicit flags override it; lists make a grid")
    tr.add_argument("--print-config", action="store_true", help="print the resolved config as TOML and exit")
    tr.add_argument("--track", action="extend", nargs="+", choices=TRACKERS, default=[],
                    help="also log to TensorBoard (RUN_DIR/tb) and/or W&B; kept for --resume "
                         "(needs pip install 'jaxlander[track]')")
    tr.add_argument("--wandb-project", default=None, help="W&B project (with --track wandb)")
    tr.add_argument("--wandb-entity", default=None, help="W&B entity (with --track wandb)")
    video.add_flags(tr)
    launch.add_flags(tr)
    _add_config_flags(tr)

    ev = sub.add_parser("evaluate", help="evaluate a run's final agents; prints JSON")
    ev.add_argument("run_dir")
    ev.add_argument("--episodes", type=int, default=100)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--epsilon", type=float, default=0.0, help="ε-greedy evaluation (default greedy)")
    ev.add_argument("--params", choices=("best", "final"), default=None,
                    help="the best params of the evaluations during training, or the final ones "
                         "(default: best where an agent has them)")
    ev.add_argument("--video", default=None, metavar="FILE.mp4", help="also render one episode of agent 0")
    ev.add_argument("--no-compile-cache", action="store_true", help=COMPILE_CACHE_HELP)

    pl = sub.add_parser("plot", help="plot episode returns of runs (report Figures 2-4)")
    pl.add_argument("run_dirs", nargs="+")
    pl.add_argument("--out", required=True, metavar="FIG.png")
    return parser


def _explicit_config_flags(ns) -> dict:
    """The Config fields given as flags (not --preset, which has its own default)."""
    return {f.name: getattr(ns, f.name) for f in dataclasses.fields(Config)
            if f.name != "preset" and hasattr(ns, f.name)}


def config_from_args(ns: argparse.Namespace) -> Config:
    """The preset for the chosen algo, overridden by every flag given explicitly.

    Hyperparameters of VARIABLE_FIELDS given several values make a grid: the population trains
    their product (with the preset of each combination's algo), each with every seed.
    """
    from jaxlander.config.files import read_config_file

    given = _explicit_config_flags(ns)
    try:
        if "seeds" in given:
            given["seeds"] = _seed_list(given["seeds"])
        if "hidden" in given:
            given["hidden"] = tuple(int(h) for h in given["hidden"])
    except ValueError as exc:
        raise UsageError(f"--seeds and --hidden take integers (seeds also ranges like 0-9): {exc}") from None
    file = read_config_file(ns.config) if getattr(ns, "config", None) else {}
    variants = file.pop("variants", ())
    if variants and any(k in given for k in VARIABLE_FIELDS):  # a run's grid is taken as it is
        raise UsageError(f"--config {ns.config} lists variants (a grid); change {', '.join(VARIABLE_FIELDS)} there")
    given = {**{k: v if k not in VARIABLE_FIELDS or isinstance(v, list) else [v] for k, v in file.items()}, **given}
    name = given["preset"] = ns.preset or file.get("preset") or "fast"
    lists = {k: tuple(given.pop(k)) for k in VARIABLE_FIELDS if k in given and len(given[k]) > 1}
    given.update({k: given[k][0] for k in VARIABLE_FIELDS if k in given})
    if variants:
        return validate(preset(name, given.get("algo", "double_dqn")).replace(**given, variants=variants))
    if lists:
        return validate(grid(lambda algo: preset(name, algo), given, lists))
    return validate(preset(name, given.get("algo", "double_dqn")).replace(**given))


def _check_same_config(ns, saved: Config) -> None:
    """Refuse a resume whose explicitly given flags differ from the run's config."""
    from jaxlander.config.experiment import variant_configs

    names = list(_explicit_config_flags(ns)) + (["preset"] if ns.preset is not None else [])
    if not names:
        return
    wanted = config_from_args(argparse.Namespace(**{**vars(ns), "preset": ns.preset or saved.preset}))
    for name in names:
        if name == "seeds":
            ours, theirs = [str(list(saved.seeds))], [str(list(wanted.seeds))]
        else:
            ours = sorted({str(getattr(v, name)) for v in variant_configs(saved)})
            theirs = sorted({str(getattr(v, name)) for v in variant_configs(wanted)})
        if ours != theirs:
            raise ConfigError(f"{_flag(name)} {' '.join(theirs)} differs from the run's {' '.join(ours)}; "
                              f"resuming with a different config is not allowed")


@contextlib.contextmanager
def _out_of_memory_is_one_line(run_dir, config: Config | None = None):
    """An allocation failure mid-run (another process took the memory) becomes a TrainingError
    (one line, exit 1) naming the agents and buffer size; the checkpoints are left as they are."""
    import jax

    from jaxlander.runtime import checkpoint
    from jaxlander.system import memory
    from jaxlander.errors import TrainingError

    try:
        yield
    except (jax.errors.JaxRuntimeError, MemoryError) as exc:
        if not (isinstance(exc, MemoryError) or memory.is_out_of_memory(exc)):
            raise
        if config is None:
            config = Config.from_dict(json.loads((Path(run_dir) / "config.json").read_text()))
        found = checkpoint.checkpoints(run_dir) if Path(run_dir).is_dir() else []
        raise TrainingError(memory.oom_message(config, found[0] if found else None)) from None


def _run_config(run_dir: Path) -> Config | None:
    """RUN_DIR/config.json of a run to resume (None if there is none: resume says so); one line
    (a UsageError) if it is not JSON or not a valid config."""
    path = run_dir / "config.json"
    if not path.is_file():
        return None
    try:
        saved = json.loads(path.read_text())
        if not isinstance(saved, dict):
            raise ValueError(f"a JSON {type(saved).__name__}, not an object")
        return validate(Config.from_dict(saved))
    except (OSError, ValueError, TypeError) as exc:  # ConfigError and JSON errors are ValueErrors
        raise UsageError(f"--resume {run_dir}: {path} is not a readable jaxlander config ({exc}); "
                         f"it cannot be resumed") from None


def _check_creatable(out: Path) -> None:
    """Refuse an --out that cannot be created or written, before anything starts. Train makes the
    directory; this only makes and removes a probe in its nearest existing ancestor (permission
    bits do not tell for root, read-only mounts or /proc)."""
    existing = next(p for p in (out.absolute(), *out.absolute().parents) if p.exists())
    if not existing.is_dir():
        if existing == out.absolute():
            return  # train refuses an --out that exists, in its own words
        raise UsageError(f"--out {out}: {existing} is not a directory")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".jaxlander-probe-", dir=existing))
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write in {existing} ({exc.strerror or exc})") from None


def _train(ns) -> int:
    from jaxlander.system import placement

    if launch.wanted(ns):  # a sharded study: --shards, --shard, --merge, or --resume of a study
        return launch.main(ns)

    if placement.backend() != "cpu":
        placement.gpu_memory_default()
    from jaxlander.system.placement import default_pin_cpu
    from jaxlander.api.training import resume, train

    def placement(pin: bool):  # pinned runs get the env worker where it is supported and not refused
        return default_pin_cpu(env_worker=not ns.no_env_worker) if pin else False

    if ns.resume is not None:
        if ns.out is not None:
            raise UsageError("--resume continues RUN_DIR in place; do not give --out with it")
        if ns.config is not None or ns.print_config:
            raise UsageError("--resume continues RUN_DIR with its own config; do not give --config or "
                             "--print-config with it")
        saved_config = _run_config(Path(ns.resume))
        pin = placement(not (ns.no_pin_cpu or (saved_config is not None and saved_config.async_envs)))
        with _out_of_memory_is_one_line(ns.resume):
            result = resume(ns.resume, progress=not ns.no_progress, pin_cpu=pin,
                            check=lambda saved: _check_same_config(ns, saved), track=_tracking(ns, ns.resume),
                            callbacks=_videos(ns, saved_config, ns.resume), compile_cache=not ns.no_compile_cache)
        out = ns.resume
    else:
        config = config_from_args(ns)
        if ns.print_config:
            from jaxlander.config.files import to_toml

            print(to_toml(config), end="")
            return 0
        out = ns.out or os.path.join("runs", time.strftime("%Y%m%d-%H%M%S"))
        _check_creatable(Path(out))
        pin = placement(not (ns.no_pin_cpu or config.async_envs or config.overlap))
        with _out_of_memory_is_one_line(out, config):
            result = train(config, out=out, progress=not ns.no_progress, pin_cpu=pin, track=_tracking(ns),
                           callbacks=_videos(ns, config, out), compile_cache=not ns.no_compile_cache)
    print_summary(out, result.summary)
    return 0


def _videos(ns, config, run_dir) -> list:
    """The --capture-video callbacks; a bad video flag is a UsageError (one line)."""
    try:
        return video.recorders(ns, config, run_dir)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _tracking(ns, run_dir=None) -> Tracking | None:
    """The trackers of --track (None without it: a resume keeps the run's own; its W&B id is kept)."""
    if not ns.track:
        return None
    saved = Tracking.load(Path(run_dir)) if run_dir is not None and Path(run_dir).is_dir() else Tracking()
    return Tracking(tuple(dict.fromkeys(ns.track)), ns.wandb_project or saved.wandb_project,
                    ns.wandb_entity or saved.wandb_entity, saved.wandb_id)


def _evaluate(ns) -> int:
    from jaxlander.system.compile_cache import apply as apply_compile_cache
    from jaxlander.runtime.rollout import evaluate_policies, record_video, summarize
    from jaxlander.api.trained import load_policies

    if ns.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {ns.episodes}")
    if not 0.0 <= ns.epsilon <= 1.0:
        raise UsageError(f"--epsilon must be in [0, 1], got {ns.epsilon}")
    apply_compile_cache(not ns.no_compile_cache)
    policies = load_policies(Path(ns.run_dir), ns.params)
    returns = evaluate_policies(policies, ns.episodes, seed=ns.seed, epsilon=ns.epsilon)
    report = summarize(returns.reshape(-1))
    report["agents"] = [dict(seed=p.config.seeds[0], params=p.params_source, **summarize(r))
                        for p, r in zip(policies, returns)]
    if ns.video:
        report["video"] = ns.video
        report["video_return"] = record_video(policies[0], ns.video, seed=ns.seed, epsilon=ns.epsilon)
    print(json.dumps(report, indent=2))
    return 0


def _plot(ns) -> int:
    from jaxlander.api.plot import plot_runs

    plot_runs([Path(d) for d in ns.run_dirs], Path(ns.out))
    print(ns.out)
    return 0


EXIT_FAILURE = 1


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def main(argv=None) -> int:
    """Exit codes: 0 done (or nothing left to resume), 1 training failed (env error, every agent
    diverged, a checkpoint could not be written, out of memory mid-run, a shard failed), 2 bad input
    (a run that cannot fit in memory, a run directory another process is training in), 128 + signal
    after SIGINT/SIGTERM/SIGUSR2."""
    args = sys.argv[1:] if argv is None else [str(a) for a in argv]
    if args[:1] == ["train"] and "--no-pin-cpu" not in args:
        from jaxlander.system import placement

        placement.claim_loop_core()
    from jaxlander.runtime.checkpoint import CheckpointError, CheckpointSaveError
    from jaxlander.envs.vector import EnvError
    from jaxlander.runtime.rollout import MissingDependency
    from jaxlander.study.merge import MergeError
    from jaxlander.runtime.rundir import RunDirLocked
    from jaxlander.runtime.runlog import LogError
    from jaxlander.api.trained import PolicyError
    from jaxlander.errors import AlreadyFinished, Interrupted, TrainingError

    try:
        ns = build_parser().parse_args(argv)
        return {"train": _train, "evaluate": _evaluate, "plot": _plot}[ns.command](ns)
    except (UsageError, ConfigError, EnvError, CheckpointError, MissingDependency, FileNotFoundError,
            RunDirLocked, TrackingError, PolicyError, LogError, MergeError) as exc:
        print(f"jaxlander: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except (TrainingError, CheckpointSaveError) as exc:
        print(f"jaxlander: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_FAILURE
    except AlreadyFinished as exc:
        print(f"jaxlander: {_one_line(exc)}")
        return 0
    except Interrupted as exc:
        run_dir = exc.path.parent.parent if exc.path is not None else "RUN_DIR"
        print(f"jaxlander: {_one_line(exc)}; continue with: jaxlander train --resume {run_dir}", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print("jaxlander: interrupted", file=sys.stderr)
        return 130

