"""`jaxlander.tune`: Optuna trials as the agents of one vmapped population, pruned by evaluation.

A tune of N trials is a run of N agents under --max-live K (runtime/loop.py): K slots train at
once, and each agent's per-agent hyperparameters are decided when a slot frees and it starts,
by an Optuna ask. Agent g is trial number g (agents start in index order, and each start asks
once), its seed the base seed + g. Each evaluation during training reports its score (the
--eval-lcb-z score) as the trial's intermediate value at its env step; the pruner may stop it
there, which frees its slot as a solved agent's would. A trial that stops otherwise is told its
best evaluation score: the score that picks its best params, so "best" means what it means in
`train`. The tune directory is the run's directory, plus optuna.db, tune.json and the outputs
(trials.csv, best.toml, the plots), so `plot`, `evaluate`, `export` and TensorBoard read it as a
run.

Exact resume: asks depend only on the study's history, which is deterministic given the env
steps: the sampler is made afresh for each ask, seeded by (study seed, trial number), and TPE and
the random sampler hold nothing else. Each pruning decision is written to the trial (user attr
`prune@STEP`) before its report, so a replayed evaluation repeats the decision instead of asking
a pruner that now sees a later history. After a kill:
- a trial in storage that the checkpoint does not know (killed between the ask and the checkpoint
  that records it) is taken by its agent when the replay starts it, with its stored params;
- a trial told in storage but live in the checkpoint (killed between the tell and the checkpoint)
  is replayed bitwise, its reports and its tell not written twice.
"""

from __future__ import annotations

import copy
import csv
import itertools
import json
import os
import warnings
from pathlib import Path

from jaxlander.api.training import resume, train
from jaxlander.config import Config, ConfigError, Execution, members, validate
from jaxlander.config.choices import SELECTORS
from jaxlander.config.files import to_toml
from jaxlander.config.space import PRUNERS, SAMPLERS, Param, parse_space, read_space, space_dict
from jaxlander.errors import AlreadyFinished, MissingDependency, TrainingError
from jaxlander.runtime.records import AgentRecord

TUNE_FILE = "tune.json"
STUDY_NAME = "jaxlander"
EXTRA = "pip install 'jaxlander[tune]'"


def _optuna():
    try:
        import optuna
    except ImportError:
        raise MissingDependency(f"jaxlander tune needs Optuna: {EXTRA}") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    return optuna


def distribution(p: Param):
    """The Optuna distribution of a space's Param."""
    d = _optuna().distributions
    if p.kind == "categorical":
        return d.CategoricalDistribution(p.choices)
    if p.kind == "int":
        return d.IntDistribution(p.low, p.high, log=p.log, step=p.step or 1)
    return d.FloatDistribution(p.low, p.high, log=p.log, step=p.step)


class Trials:
    """The runtime's trials hook (runtime/loop.py `_Run(trials=...)`): agent g is trial g."""

    def __init__(self, tune_dir: Path, params: tuple, storage: str, seed: int, sampler: str, pruner: str,
                 total_steps: int, startup_trials: int):
        self.tune_dir, self.space, self.storage_url, self.seed = Path(tune_dir), params, storage, seed
        self.sampler_name, self.pruner_name, self.total_steps = sampler, pruner, total_steps
        self.startup_trials = startup_trials
        self.distributions = {p.name: distribution(p) for p in params}
        self.study = None  # opened at the first use, inside the run's locked directory
        self.params: dict = {}  # agent -> its trial's params, for each agent started
        self.told: set = set()  # agents whose trial is finished (told or pruned)

    # ---- the study ---------------------------------------------------------------------------
    def open(self):
        if self.study is None:
            self.study = open_study(self.storage_url, self._pruner())
        return self.study

    def _pruner(self):
        pr = _optuna().pruners
        if self.pruner_name == "none":
            return pr.NopPruner()
        if self.pruner_name == "halving":
            return pr.SuccessiveHalvingPruner()
        if self.pruner_name == "hyperband":  # max_resource given: "auto" would depend on when it first prunes
            return pr.HyperbandPruner(max_resource=self.total_steps)
        # rl-zoo's choice: no pruning before 5 trials have completed, nor in a trial's first third
        return pr.MedianPruner(n_startup_trials=5, n_warmup_steps=self.total_steps // 3)

    def _sampler(self, number: int):
        """A fresh sampler for trial `number`'s ask: its draws depend on the history alone."""
        s = _optuna().samplers
        seed = (self.seed * 1_000_003 + number) % 2**32
        if self.sampler_name == "random":
            return s.RandomSampler(seed=seed)
        return s.TPESampler(seed=seed, n_startup_trials=self.startup_trials)

    def _trial(self, g: int):
        return self.open().get_trials(deepcopy=False)[g]

    def _trial_id(self, g: int) -> int:
        return self._trial(g)._trial_id

    # ---- the hooks ---------------------------------------------------------------------------
    def program(self, config: Config) -> Config:
        """The config whose choices the program compiles in: the selectors a categorical may pick
        (algo, target_update, ...) as variants, so each agent selects its own."""
        fields = {f.name for f in SELECTORS}
        cats = [p for p in self.space if p.kind == "categorical" and p.name in fields]
        if not cats:
            return config
        combos = itertools.product(*[p.choices for p in cats])
        return config.replace(variants=tuple(tuple(zip([p.name for p in cats], c)) for c in combos))

    def config_for(self, g: int, member: Config) -> Config:
        """Agent g's config, as it starts: trial g's params (asked now, or as a killed run asked)."""
        study = self.open()
        trials = study.get_trials(deepcopy=False)
        if g < len(trials):
            params = dict(trials[g].params)  # asked before a kill the checkpoint did not see
        elif g == len(trials):
            params = self.ask(study, g)
        else:
            raise TrainingError(f"the study in {self.storage_url} has {len(trials)} trials; trial {g} cannot be "
                                f"asked before the ones between")
        self.params[g] = params
        return self._member(member, g, params)

    def ask(self, study, g: int) -> dict:
        study.sampler = self._sampler(g)
        trial = study.ask(self.distributions)
        if trial.number != g:
            raise TrainingError(f"another writer added trials to {self.storage_url}: expected trial {g}, got "
                                f"{trial.number}")
        return dict(trial.params)

    @staticmethod
    def _member(member: Config, g: int, params: dict) -> Config:
        try:
            return validate(member.replace(**params))
        except ConfigError as exc:
            raise TrainingError(f"trial {g}'s params {params} break a rule of the config: {exc}") from None

    def report(self, rec: AgentRecord, score: float, may_prune: bool, wall: float) -> bool:
        """Agent `rec`'s evaluation at its env step scored `score`: its intermediate value. Whether
        the pruner stops it (decided once; a replay reads the decision back)."""
        optuna = _optuna()
        g, step = rec.index, int(rec.env_steps)
        ft = self._trial(g)
        key = f"prune@{step}"
        if ft.state.is_finished():  # told before a kill: a replay, nothing written again
            decision = bool(ft.user_attrs.get(key, False))
            if decision:
                self.told.add(g)
            return decision
        study, storage = self.open(), self.study._storage
        decision = ft.user_attrs.get(key)
        if decision is None:
            decision = bool(may_prune) and self._prunes(study, ft, step, score)
            storage.set_trial_user_attr(ft._trial_id, key, decision)
        if step not in ft.intermediate_values:
            storage.set_trial_intermediate_value(ft._trial_id, step, float(score))
        if decision:
            self._attrs(ft._trial_id, rec, wall)
            study.tell(g, state=optuna.trial.TrialState.PRUNED)
            self.told.add(g)
        return bool(decision)

    def _prunes(self, study, ft, step: int, score: float) -> bool:
        trial = copy.deepcopy(ft)
        trial.intermediate_values = {**trial.intermediate_values, step: float(score)}
        return bool(study.pruner.prune(study, trial))

    def finished(self, rec: AgentRecord, wall: float) -> None:
        """Agent `rec` stopped (its steps, solved, diverged): tell its trial its best score (FAIL
        without an evaluation)."""
        g = rec.index
        if g in self.told:
            return
        self.told.add(g)
        ft = self._trial(g)
        if ft.state.is_finished():  # told before a kill
            return
        self._attrs(ft._trial_id, rec, wall)
        state = _optuna().trial.TrialState
        if rec.best_eval_score is None:
            self.study.tell(g, state=state.FAIL)
        else:
            self.study.tell(g, float(rec.best_eval_score))

    def _attrs(self, trial_id: int, rec: AgentRecord, wall: float) -> None:
        storage = self.study._storage
        for k, v in (("agent", rec.index), ("seed", rec.seed), ("env_steps", int(rec.env_steps)),
                     ("wall_s", round(wall - rec.started_wall_s, 3)), ("diverged", rec.diverged_at is not None),
                     ("best_eval_env_steps", rec.best_eval_env_steps)):
            storage.set_trial_user_attr(trial_id, k, v)

    # ---- checkpoints -------------------------------------------------------------------------
    def host_state(self) -> dict:
        return {"params": {str(g): p for g, p in sorted(self.params.items())}, "told": sorted(self.told)}

    def restore(self, saved: dict | None, agent_configs: list) -> dict:
        """The checkpoint's trials; returns {agent: config} of the agents it had started."""
        saved = saved or {"params": {}, "told": []}
        self.params = {int(g): p for g, p in saved["params"].items()}
        self.told = set(saved["told"])
        return {g: self._member(agent_configs[g], g, p) for g, p in self.params.items()}


def open_study(storage: str, pruner=None):
    """The tune's study in `storage` (created if absent); a storage that cannot be opened is one line."""
    optuna = _optuna()
    try:
        return optuna.create_study(storage=storage, study_name=STUDY_NAME, direction="maximize", pruner=pruner,
                                   load_if_exists=True)
    except Exception as exc:  # SQLAlchemy's errors, a bad URL's ValueError, ...
        raise ConfigError(f"--storage {storage} cannot be opened: {' '.join(str(exc).split())[:300]}") from None


def _storage_url(out: Path, storage: str | None) -> str:
    return storage if storage else f"sqlite:///{out.resolve() / 'optuna.db'}"


def tune(base: Config, space, trials: int, max_live: int | None = None, out=None, storage: str | None = None,
         sampler: str = "tpe", pruner: str = "median", startup_trials: int = 10, execution: Execution | None = None,
         progress: bool | None = None):
    """Tune `base`'s per-agent hyperparameters over `space` ({field: {type, low, high, log, step,
    choices}}, a space file's tables, or the path of one): `trials` Optuna trials, `max_live` of
    them (default min(trials, 8)) training at once as one vmapped population, in the tune
    directory `out`. Samplers: "tpe" (startup_trials random trials first) or "random"; pruners:
    "median", "halving", "hyperband", "none". Storage: an Optuna storage URL (default a SQLite file
    in `out`). Returns the optuna Study (`study.best_trial`, `study.trials_dataframe()`).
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
    s0 = base.seeds[0]
    config = base.replace(seeds=tuple(range(s0, s0 + trials)), max_live=k)
    url = _storage_url(out, storage)
    if storage:  # one the user gave: open it now, so a bad one is one line before anything runs
        found = open_study(url)
        if found.get_trials(deepcopy=False):
            raise ConfigError(f"--storage {storage} already holds study {STUDY_NAME!r} with trials; continue it "
                              f"with --resume {out}, or give another storage")
    meta = {"space": space_dict(params), "trials": trials, "max_live": k, "storage": url,
            "storage_given": bool(storage), "sampler": sampler, "pruner": pruner, "startup_trials": startup_trials, "seed": s0,
            "optuna": optuna.__version__}
    hook = _TrialsWithMeta(out, meta, params, config)
    result = _train(config, out, hook, execution, progress)
    return _finish(out, hook, config, result)


def resume_tune(out, execution: Execution | None = None, progress: bool | None = None):
    """Continue the tune in `out` after a stop or a kill, exactly; returns the study. A tune that
    had finished its trials writes its outputs again (they are the storage's) and returns."""
    _optuna()
    out = Path(out)
    meta_path = out / TUNE_FILE
    if not meta_path.is_file():
        raise ConfigError(f"{out} is not a jaxlander tune directory (no {TUNE_FILE})")
    meta = json.loads(meta_path.read_text())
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
        super().__init__(out, params, meta["storage"], meta["seed"], meta["sampler"], meta["pruner"],
                         config.total_steps, meta["startup_trials"])
        self.meta = meta

    def open(self):
        path = self.tune_dir / TUNE_FILE
        if self.study is None and not path.exists():
            tmp = self.tune_dir / f".{TUNE_FILE}.tmp"
            tmp.write_text(json.dumps(self.meta, indent=2) + "\n")
            os.replace(tmp, path)
        return super().open()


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
        raise ConfigError("tune scores trials by their evaluations during training: give --eval-every > 0 "
                          "(the fast preset has it)")
    if base.variants:
        raise ConfigError("tune searches the space, not a grid: give each field of the base config one value")
    if len(base.seeds) != 1:
        raise ConfigError(f"tune gives trial i the seed SEED + i: give one --seeds value, got {list(base.seeds)}")


# ---- outputs ---------------------------------------------------------------------------------
def _finish(out: Path, hook: Trials, config: Config, result):
    study = hook.open()
    write_outputs(out, study, config)
    return study


def best_config(config: Config, trial) -> Config:
    """The config of `trial` (a FrozenTrial of the tune of `config`) as one run: its seed, its params."""
    member = members(config)[trial.number]
    return validate(member.replace(**trial.params, max_live=0))


def write_outputs(out: Path, study, config: Config) -> None:
    """trials.csv, best.toml and the plots, all from the storage (so a resume writes them again)."""
    optuna = _optuna()
    trials = study.get_trials(deepcopy=False)
    names = list(dict.fromkeys(k for t in trials for k in t.params))
    tmp = out / ".trials.csv.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["trial", "state", "score", *names, "seed", "env_steps", "best_eval_env_steps", "wall_s",
                    "evaluations"])
        for t in trials:
            a = t.user_attrs
            w.writerow([t.number, t.state.name, "" if t.value is None else repr(t.value),
                        *[t.params.get(n, "") for n in names], a.get("seed", config.seeds[0] + t.number),
                        a.get("env_steps", ""), a.get("best_eval_env_steps", "") or "", a.get("wall_s", ""),
                        len(t.intermediate_values)])
    os.replace(tmp, out / "trials.csv")
    done = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    if done:
        best = study.best_trial
        text = (f"# the best trial of the tune in {out} (trial {best.number}, score {best.value:.6g});\n"
                f"# run it with: jaxlander train --config best.toml\n" + to_toml(best_config(config, best)))
        (out / "best.toml").write_text(text)
    _plots(out, study, len(done))


def _plots(out: Path, study, completed: int) -> None:
    """Optuna's optimization history and parameter importances (PED-ANOVA: no scikit-learn), as PNGs."""
    optuna = _optuna()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vis = optuna.visualization.matplotlib
    if completed >= 1:
        ax = vis.plot_optimization_history(study)
        ax.figure.savefig(out / "optimization_history.png", dpi=100, bbox_inches="tight")
        plt.close(ax.figure)
    if completed >= 2 and len(study.best_trial.params) >= 1:
        try:
            ev = optuna.importance.PedAnovaImportanceEvaluator()
            ax = vis.plot_param_importances(study, evaluator=ev)
            ax.figure.savefig(out / "param_importances.png", dpi=100, bbox_inches="tight")
            plt.close(ax.figure)
        except (ValueError, RuntimeError, ZeroDivisionError) as exc:  # too few distinct trials, say
            (out / "param_importances.txt").write_text(f"no importances: {exc}\n")


def describe_best(out: Path, study) -> str:
    """One paragraph for the CLI's end: trials by state, the best trial and its params."""
    optuna = _optuna()
    trials = study.get_trials(deepcopy=False)
    counts = {s.name.lower(): sum(t.state == s for t in trials) for s in optuna.trial.TrialState}
    parts = ", ".join(f"{n} {k}" for k, n in counts.items() if n)
    lines = [f"{out}: {len(trials)} trials ({parts})"]
    if any(t.state == optuna.trial.TrialState.COMPLETE for t in trials):
        b = study.best_trial
        lines.append(f"best: trial {b.number}, score {b.value:.2f}, " +
                     ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in b.params.items()))
        lines.append(f"train it: jaxlander train --config {out / 'best.toml'}; its params: jaxlander export {out} "
                     f"OUT --agent {b.number}")
    return "\n".join(lines)
