"""What the parsed flags give (cli/parser.py defines them): the Config (the preset, then --config
FILE, then the flags given), the Execution and the launcher, and the checks of flags that only go
together. Nothing here imports JAX.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
from pathlib import Path

from jaxlander.cli.config_flags import flag_of
from jaxlander.cli.parser import seed_list
from jaxlander.cli.study_flags import LAUNCHER_ONLY, SHARD_FLAGS
from jaxlander.config import (
    VARIABLE_FIELDS,
    Config,
    ConfigError,
    Execution,
    families,
    grid,
    preset,
    validate,
    variant_configs,
)
from jaxlander.config.execution import RUN_FIELDS
from jaxlander.config.files import read_config_file
from jaxlander.errors import UsageError
from jaxlander.runtime import shards
from jaxlander.runtime.tracking import Tracking
from jaxlander.study.options import Launch


def check_video_flags(ns) -> None:
    """A video flag without --capture-video is a UsageError (one line)."""
    if not ns.capture_video:
        given = [
            f for f, v in (("--video-every", ns.video_every), ("--video-agents", ns.video_agents)) if v is not None
        ]
        if given:
            raise UsageError(f"{' and '.join(given)} only appl{'y' if len(given) > 1 else 'ies'} with --capture-video")


def wanted(ns) -> bool:
    """Whether the train command is about a study (and so handled here)."""
    return any(getattr(ns, f, None) is not None for f in SHARD_FLAGS) or (
        ns.resume is not None and shards.is_study(ns.resume)
    )


def explicit_config_flags(ns) -> dict:
    """The Config fields given as flags (not --preset, which has its own default), the algorithm
    families' own hyperparameters (config/families) included."""
    names = [f.name for f in dataclasses.fields(Config) if f.name != "preset"] + list(families.HYPERS)
    return {name: getattr(ns, name) for name in names if hasattr(ns, name)}


def config_from_args(ns: argparse.Namespace) -> Config:
    """The preset for the chosen algo, overridden by every flag given explicitly.

    Hyperparameters of VARIABLE_FIELDS given several values make a grid: the population trains
    their product (with the preset of each combination's algo), each with every seed. A value
    that --config FILE gave and a rule refuses is reported by the file and key, not as a flag.
    """
    flags = set(explicit_config_flags(ns))
    try:
        return _config_from_args(ns)
    except ConfigError as exc:
        if not getattr(ns, "config", None):
            raise
        raise _in_file(exc, ns.config, set(_config_file(ns)) - flags) from None


def _in_file(exc: ConfigError, path, from_file: set) -> ConfigError:
    """`exc` with each flag of a field that only `path` gave written as the file's key."""
    text = str(exc)
    for name in sorted(from_file, key=len, reverse=True):
        text, n = re.subn(rf"--{re.escape(name.replace('_', '-'))}(?![\w-])", name, text)
        if n and not text.startswith("--config "):
            text = f"--config {path}: {text}"
    return ConfigError(text)


def _config_from_args(ns: argparse.Namespace) -> Config:
    given = explicit_config_flags(ns)
    try:
        if "seeds" in given:
            given["seeds"] = seed_list(given["seeds"])
        if "hidden" in given:
            given["hidden"] = tuple(int(h) for h in given["hidden"])
        for key in ("env_imports", "imports"):
            if key in given:
                given[key] = tuple(given[key])
    except ValueError as exc:
        raise UsageError(f"--seeds and --hidden take integers (seeds also ranges like 0-9): {exc}") from None
    file = _config_file(ns)
    file = {k: v for k, v in file.items() if k not in RUN_FIELDS}  # execution_from_args takes those
    variants = file.pop("variants", ())
    if variants and any(k in given for k in VARIABLE_FIELDS):  # a run's grid is taken as it is
        raise UsageError(f"--config {ns.config} lists variants (a grid); change {', '.join(VARIABLE_FIELDS)} there")
    given = {**{k: v if k not in VARIABLE_FIELDS or isinstance(v, list) else [v] for k, v in file.items()}, **given}
    name = given["preset"] = ns.preset or file.get("preset") or "fast"
    lists = {k: tuple(given.pop(k)) for k in VARIABLE_FIELDS if k in given and len(given[k]) > 1}
    given.update({k: given[k][0] for k in VARIABLE_FIELDS if k in given})
    if variants:
        config = validate(preset(name, given.get("algo", "double_dqn")).replace(**given, variants=variants))
    elif lists:
        config = validate(grid(lambda algo: preset(name, algo), given, lists))
    else:
        config = validate(preset(name, given.get("algo", "double_dqn")).replace(**given))
    # a flag its family does not take even at its default value (--loss for C51); a file's keys are
    # not checked so (a run's config.json holds every field), only their values (validate)
    families.check_given(config, [k for k in explicit_config_flags(ns) if k != "preset"])
    return config


def check_same_config(ns, saved: Config) -> None:
    """Refuse a resume whose explicitly given flags differ from the run's config."""
    names = list(explicit_config_flags(ns)) + (["preset"] if ns.preset is not None else [])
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
            raise ConfigError(
                f"{flag_of(name)} {' '.join(theirs)} differs from the run's {' '.join(ours)}; "
                f"resuming with a different config is not allowed"
            )


def check_study_flags(ns) -> None:
    """Refuse study flags that do not go together (one line, before anything is written)."""
    given = [f for f in SHARD_FLAGS if getattr(ns, f, None) is not None]
    if getattr(ns, "learners", None) is not None:
        raise UsageError(
            "--learners cuts one run into learner processes; a study's shards are its learners "
            "(give --shards N, or --learners K alone)"
        )
    if ns.merge is not None:
        others = [f for f in given if f != "merge"] + [f for f in ("resume", "out", "config") if getattr(ns, f)]
        if others or explicit_config_flags(ns) or ns.preset:
            raise UsageError("--merge OUT merges a finished study as it is; give it alone")
        return
    if ns.shards is None and ns.shard is None and not (ns.resume is not None and shards.is_study(ns.resume)):
        raise UsageError(
            f"{', '.join('--' + f.replace('_', '-') for f in given)} {'need' if len(given) > 1 else 'needs'} "
            f"--shards N, --shard I/N or --resume of a sharded study"
        )
    if ns.shards is not None and ns.shard is not None:
        raise UsageError("give --shards N (launch them all) or --shard I/N (run one here), not both")
    if ns.shards is not None and ns.resume is not None:
        raise UsageError("--resume continues the study's own shards; do not give --shards with it")
    if ns.shard is not None and any(getattr(ns, f) is not None for f in LAUNCHER_ONLY):
        raise UsageError(
            "--shard I/N runs one shard in this process; --launcher, --ray-address, "
            "--gpus-per-shard, --retries, --stall-timeout and --compile-timeout are for "
            "--shards N and --resume"
        )
    Launch(**launch_from_args(ns))  # its own rules: ranges, Ray-only flags
    if ns.track:
        raise UsageError("--track is not supported for a sharded study yet; track a shard's run directory")
    if ns.resume is not None and (ns.config is not None or ns.print_config or ns.out is not None):
        raise UsageError(
            "--resume continues the study OUT in place with its own config; do not give --out, "
            "--config or --print-config with it"
        )


def execution_from_args(ns) -> Execution:
    """How `jaxlander train` runs: the run-layout flags given (and those of --config FILE; the
    others stay None: the defaults, or on --resume the run's own), the loop pinned and the envs
    in a worker process where --env-worker or the placement rule says so, the compilation cache on."""
    layout = {k: v for k, v in _config_file(ns).items() if k in RUN_FIELDS}
    layout.update({k: getattr(ns, k) for k in RUN_FIELDS if getattr(ns, k, None) is not None})
    return Execution(
        **layout,
        pin_cpu=False if ns.no_pin_cpu else "auto",
        env_worker=ns.env_worker,
        progress=not ns.no_progress,
        compile_cache=not ns.no_compile_cache,
    )


def _config_file(ns) -> dict:
    return read_config_file(ns.config) if getattr(ns, "config", None) else {}


def launch_from_args(ns) -> dict:
    """study.run's and study.resume's launcher arguments from the study flags."""
    given = dict(
        ray_address=ns.ray_address,
        cpus_per_shard=ns.cpus_per_shard,
        gpus_per_shard=ns.gpus_per_shard,
        retries=ns.retries,
        stall_timeout=ns.stall_timeout,
        compile_timeout=ns.compile_timeout,
    )
    return dict(launcher=ns.launcher or "local", **{k: v for k, v in given.items() if v is not None})


def is_study(ns) -> bool:
    """Whether the train command is about a study (--shards, --shard, --merge, or --resume of one)."""
    return any(getattr(ns, f, None) is not None for f in SHARD_FLAGS) or (
        ns.resume is not None and shards.is_study(ns.resume)
    )


def tracking_from_args(ns, run_dir=None) -> Tracking | None:
    """The trackers of --track (None without it: a resume keeps the run's own; its W&B id is kept)."""
    if not ns.track:
        return None
    saved = Tracking.load(Path(run_dir)) if run_dir is not None and Path(run_dir).is_dir() else Tracking()
    return Tracking(
        tuple(dict.fromkeys(ns.track)),
        ns.wandb_project or saved.wandb_project,
        ns.wandb_entity or saved.wandb_entity,
        saved.wandb_id,
    )
