"""`jaxlander.tune`: Optuna trials as the agents of one vmapped population, pruned by evaluation.

    study = jaxlander.tune(base, space, trials=16, max_live=8, out="runs/t")
    study = jaxlander.resume_tune("runs/t")

A tune of N trials is a run of N agents under --max-live K: each agent's params are an Optuna ask
made as its slot frees (api/trials.py); agent g is trial g, seeded base seed + g. The tune
directory is a run directory plus optuna.db, tune.json and the outputs (api/tune_report.py). A
space that searches a shape field (config.space.SHAPE_FIELDS) runs as shape groups one after the
other (TUNE_DIR/group-<j>, --group-trials each): a group's first trial picks its shape from the
whole space, so TPE learns from the earlier groups. A shape that breaks a rule fails that trial."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path
from typing import NamedTuple

from jaxlander.api.training import resume, train
from jaxlander.api.trials import STUDY_NAME, Trials, _optuna, distribution, make_sampler, open_study
from jaxlander.api.tune_report import write_outputs
from jaxlander.config import Config, ConfigError, Execution, validate
from jaxlander.config.space import PRUNERS, SAMPLERS, Param, config_values, parse_space, read_space, space_dict
from jaxlander.errors import AlreadyFinished
from jaxlander.runtime import rundir

TUNE_FILE = "tune.json"


def _storage_url(out: Path, storage: str | None) -> str:
    return storage if storage else f"sqlite:///{out.resolve() / 'optuna.db'}"


def tune(
    base: Config,
    space,
    trials: int,
    max_live: int | None = None,
    out=None,
    storage: str | None = None,
    sampler: str = "tpe",
    pruner: str = "median",
    startup_trials: int = 10,
    execution: Execution | None = None,
    progress: bool | None = None,
    group_trials: int | None = None,
):
    """Tune `base`'s hyperparameters over `space` ({field: {type, low, high, log, step, choices}},
    a space file's tables, or the path of one): `trials` Optuna trials, `max_live` of them
    (default min(trials, 8)) training at once as one vmapped population, in the tune directory
    `out`. Samplers: "tpe" (startup_trials random trials first) or "random"; pruners: "median",
    "halving", "hyperband", "none". Storage: an Optuna storage URL (default a SQLite file in
    `out`). A space with shape fields (hidden, batch_size, ...) runs in shape groups of
    `group_trials` trials (default max_live), one after the other (the module's docstring).
    Returns the optuna Study (`study.best_trial`, `study.trials_dataframe()`).
    """
    optuna = _optuna()
    params = _space(space, base)
    _check(base, trials, sampler, pruner, startup_trials)
    if out is None:
        raise ConfigError("tune needs a directory (out=...)")
    out = Path(out)
    k = max_live if max_live else (base.max_live or min(trials, 8))
    if k < 1:
        raise ConfigError(f"--max-live must be >= 1, got {k}")
    shaped = any(p.shape for p in params)
    s0 = base.seeds[0]
    url = _storage_url(out, storage)
    _check_groups_and_storage(shaped, group_trials, storage, url, out)
    meta = {
        "space": space_dict(params),
        "trials": trials,
        "max_live": k,
        "storage": url,
        "storage_given": bool(storage),
        "sampler": sampler,
        "pruner": pruner,
        "startup_trials": startup_trials,
        "seed": s0,
        "optuna": optuna.__version__,
    }
    if shaped:
        meta.update(group_trials=group_trials or k, base=base.to_dict())
        return _run_groups(out, meta, params, base, _with_progress(execution, progress), resuming=False)
    config = base.replace(seeds=tuple(range(s0, s0 + trials)), max_live=k)
    hook = _TrialsWithMeta(out, meta, params, config)
    result = _train(config, out, hook, execution, progress)
    return _finish(out, hook, config, result)


def _check_groups_and_storage(shaped: bool, group_trials: int | None, storage: str | None, url: str, out: Path):
    """--group-trials only for a space with shape fields, and >= 1; a --storage the user gave opened
    now (so a bad one is one line before anything runs), and refused if it holds trials already."""
    if group_trials is not None and (not shaped or group_trials < 1):
        raise ConfigError(
            f"--group-trials {group_trials}: "
            + (
                "give a count >= 1"
                if shaped
                else "the space searches no shape field (hidden, batch_size, ...), so there are no groups"
            )
        )
    if storage:
        found = open_study(url)
        if found.get_trials(deepcopy=False):
            raise ConfigError(
                f"--storage {storage} already holds study {STUDY_NAME!r} with trials; continue it "
                f"with --resume {out}, or give another storage"
            )


def resume_tune(out, execution: Execution | None = None, progress: bool | None = None):
    """Continue the tune in `out` after a stop or a kill, exactly; returns the study. A tune that
    had finished its trials writes its outputs again (they are the storage's) and returns."""
    _optuna()
    out = Path(out)
    meta_path = out / TUNE_FILE
    if not meta_path.is_file():
        raise ConfigError(f"{out} is not a jaxlander tune directory (no {TUNE_FILE})")
    meta = json.loads(meta_path.read_text())
    if meta.get("group_trials"):
        base = Config.from_dict(meta["base"])
        params = parse_space(meta["space"], base, where=str(meta_path))
        return _run_groups(out, meta, params, base, _with_progress(execution, progress), resuming=True)
    config = Config.from_dict(json.loads((out / "config.json").read_text()))
    params = parse_space(meta["space"], config, where=str(meta_path))
    hook = _TrialsWithMeta(out, meta, params, config)
    try:
        result = resume(out, execution=_with_progress(execution, progress), trials=hook)
    except AlreadyFinished:
        result = None
    return _finish(out, hook, config, result)


class _TrialsWithMeta(Trials):
    """Trials that write tune.json on opening (inside the locked, prepared tune directory)."""

    def __init__(self, out: Path, meta: dict, params: tuple, config: Config):
        super().__init__(
            out, params, meta["storage"], meta["seed"], meta["sampler"], meta["pruner"], config, meta["startup_trials"]
        )
        self.meta = meta

    def open(self):
        path = self.tune_dir / TUNE_FILE
        if self.study is None and not path.exists():
            _write_json(path, self.meta)
        return super().open()


def _write_json(path: Path, data: dict) -> None:
    tmp = path.parent / f".{path.name}.tmp"
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)


# ---- shape groups ----------------------------------------------------------------------------
class Group(NamedTuple):
    """Shape group `index`: trials offset .. offset + size - 1, trained as one run of `config`."""

    index: int
    offset: int
    size: int
    shape: dict  # the shape fields' values, as Optuna stores them (PartialFixedSampler's)
    config: Config

    @property
    def name(self) -> str:
        return f"group-{self.index:03d}"


def _run_groups(out: Path, meta: dict, params: tuple, base: Config, execution: Execution | None, resuming: bool):
    """Train the shape groups one after the other, each a run in OUT/group-<j>: the finished ones
    skipped, the one a kill stopped resumed from its checkpoint, the rest started."""
    if not resuming:
        if rundir.holds_files(out):
            raise ConfigError(
                f"out={str(out)!r} already holds files; choose another directory, or continue the tune "
                f"there with resume_tune"
            )
        out.mkdir(parents=True, exist_ok=True)
    with rundir.run_lock(out):  # one writer per tune directory, as per run directory
        if not (out / TUNE_FILE).exists():
            _write_json(out / TUNE_FILE, meta)
        study = open_study(meta["storage"])
        for group in _groups(study, meta, params, base, ask=True):
            gdir = out / group.name
            if (gdir / "summary.json").is_file():
                continue  # a finished group: its trials are told
            hook = Trials(
                out,
                params,
                meta["storage"],
                meta["seed"],
                meta["sampler"],
                meta["pruner"],
                group.config,
                meta["startup_trials"],
                offset=group.offset,
                fixed=group.shape,
                run=group.name,
            )
            if (gdir / "config.json").is_file():
                with contextlib.suppress(AlreadyFinished):
                    resume(gdir, execution=execution, trials=hook)
            else:  # not started, or killed before its run directory held its config: nothing is kept
                shutil.rmtree(gdir, ignore_errors=True)
                train(group.config, out=gdir, execution=execution, trials=hook)
        write_outputs(out, study, base, params, list(_groups(study, meta, params, base, ask=False)))
    return study


def _groups(study, meta: dict, params: tuple, base: Config, ask: bool):
    """The tune's shape groups in order, each read back from the storage: its shape is its first
    trial's (asked here, from the whole space, where `ask` and the storage has none yet). A first
    trial whose shape breaks a rule is failed, and the next trial opens the group."""
    optuna = _optuna()
    n, m, k, s0 = meta["trials"], meta["group_trials"], meta["max_live"], meta["seed"]
    shape_names = [p.name for p in params if p.shape]
    distributions = {p.name: distribution(p) for p in params}
    offset, index = 0, 0
    while offset < n:
        trials = study.get_trials(deepcopy=False)
        if offset == len(trials):
            if not ask:
                return
            study.sampler = make_sampler(meta["sampler"], s0, offset, meta["startup_trials"])
            study.ask(distributions)
            trials = study.get_trials(deepcopy=False)
        first = trials[offset]
        shape = {name: first.params[name] for name in shape_names}
        size = min(m, n - offset)
        try:
            config = validate(
                base.replace(
                    **config_values(params, shape),
                    seeds=tuple(range(s0 + offset, s0 + offset + size)),
                    max_live=min(k, size),
                )
            )
        except ConfigError as exc:
            if not first.state.is_finished():
                study._storage.set_trial_user_attr(first._trial_id, "error", " ".join(str(exc).split()))
                study.tell(first.number, state=optuna.trial.TrialState.FAIL)
            offset += 1
            continue
        yield Group(index, offset, size, shape, config)
        offset, index = offset + size, index + 1


def _with_progress(execution, progress):
    if progress is None:
        return execution
    return (execution or Execution()).replace(progress=progress)


def _train(config, out, hook, execution, progress):
    return train(config, out=out, execution=_with_progress(execution, progress), trials=hook)


def _space(space, base: Config) -> tuple:
    if isinstance(space, (str, os.PathLike)):
        return parse_space(read_space(space), base, where=f"--space {space}")
    if isinstance(space, dict):
        return parse_space(space, base, where="space")
    if isinstance(space, tuple) and all(isinstance(p, Param) for p in space):
        return space
    raise ConfigError(f"space must be a dict of fields or a space file's path, not {type(space).__name__}")


def _check(base: Config, trials: int, sampler: str, pruner: str, startup_trials: int) -> None:
    if not isinstance(trials, int) or trials < 1:
        raise ConfigError(f"--trials must be >= 1, got {trials}")
    if sampler not in SAMPLERS:
        raise ConfigError(f"--sampler must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    if pruner not in PRUNERS:
        raise ConfigError(f"--pruner must be one of {', '.join(PRUNERS)}, got {pruner!r}")
    if startup_trials < 0:
        raise ConfigError(f"--startup-trials must be >= 0, got {startup_trials}")
    if base.eval_every <= 0:
        raise ConfigError(
            "tune scores trials by their evaluations during training: give --eval-every > 0 (the fast preset has it)"
        )
    if base.variants:
        raise ConfigError("tune searches the space, not a grid: give each field of the base config one value")
    if len(base.seeds) != 1:
        raise ConfigError(f"tune gives trial i the seed SEED + i: give one --seeds value, got {list(base.seeds)}")


# ---- outputs ---------------------------------------------------------------------------------
def _finish(out: Path, hook: Trials, config: Config, result):
    study = hook.open()
    write_outputs(out, study, config, hook.space)
    return study
