"""The runtime's trials hook for `jaxlander tune` (runtime/loop.py `_Run(trials=...)`).

Agent g of a tune's run is trial `offset + g` (one run per shape group: api/tune.py). Each start
asks Optuna once for the agent's per-agent params (the shape fixed with PartialFixedSampler); each
evaluation reports its --eval-lcb-z score and may be pruned; a trial that stops otherwise is told
its best evaluation score.

Exact resume: each ask's sampler is made afresh, seeded by (study seed, trial number), so an ask
depends only on the study's history. Each pruning decision (and a halving pruner's rung writes) is
stored with the trial (`prune@STEP`) before its report, so a replay repeats it; min_resource is the
first evaluation's env step. After a kill, a trial asked or told after the checkpoint is taken
back by its agent, never reported or told twice."""

from __future__ import annotations

import copy
import itertools
import warnings
from pathlib import Path

from jaxlander.config import Config, ConfigError, validate
from jaxlander.config.choices import SELECTORS
from jaxlander.config.space import Param, config_values
from jaxlander.errors import MissingDependency, TrainingError
from jaxlander.runtime.records import AgentRecord

STUDY_NAME = "jaxlander"
EXTRA = "pip install 'jaxlander[tune]'"
HALVING_FACTOR = 4  # Optuna's default reduction factor, for both halving pruners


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
        return d.CategoricalDistribution(p.optuna_choices())
    if p.kind == "int":
        return d.IntDistribution(p.low, p.high, log=p.log, step=p.step or 1)
    return d.FloatDistribution(p.low, p.high, log=p.log, step=p.step)


def first_evaluation(config: Config) -> int:
    """The env step of an agent's first evaluation during training (runtime/evaluation.py's)."""
    every = config.eval_every
    return max(1, -(-config.eval_starts // every)) * every


def make_pruner(name: str, config: Config):
    """Optuna's pruner `name` for trials of `config` (steps are env steps)."""
    pr = _optuna().pruners
    if name == "none":
        return pr.NopPruner()
    if name == "halving":
        return pr.SuccessiveHalvingPruner(min_resource=first_evaluation(config), reduction_factor=HALVING_FACTOR)
    if name == "hyperband":  # both resources given: "auto" would depend on when it first prunes
        return pr.HyperbandPruner(
            min_resource=first_evaluation(config), max_resource=config.total_steps, reduction_factor=HALVING_FACTOR
        )
    # rl-zoo's choice: no pruning before 5 trials have completed, nor in a trial's first third
    return pr.MedianPruner(n_startup_trials=5, n_warmup_steps=config.total_steps // 3)


def make_sampler(name: str, seed: int, number: int, startup_trials: int, fixed: dict | None = None):
    """A fresh sampler for trial `number`'s ask: its draws depend on the history alone. fixed:
    params (Optuna's values) every draw keeps, as a shape group's."""
    s = _optuna().samplers
    seed = (seed * 1_000_003 + number) % 2**32
    if name == "random":
        sampler = s.RandomSampler(seed=seed)
    else:
        sampler = s.TPESampler(seed=seed, n_startup_trials=startup_trials)
    return s.PartialFixedSampler(fixed, sampler) if fixed else sampler


def open_study(storage: str, pruner=None):
    """The tune's study in `storage` (created if absent); a storage that cannot be opened is one line."""
    optuna = _optuna()
    try:
        return optuna.create_study(
            storage=storage, study_name=STUDY_NAME, direction="maximize", pruner=pruner, load_if_exists=True
        )
    except Exception as exc:  # noqa: BLE001 - SQLAlchemy's errors, a bad URL's ValueError, ...
        raise ConfigError(f"--storage {storage} cannot be opened: {' '.join(str(exc).split())[:300]}") from None


class Trials:
    """The runtime's trials hook: agent g of the run is trial `offset + g`."""

    def __init__(
        self,
        tune_dir: Path,
        params: tuple,
        storage: str,
        seed: int,
        sampler: str,
        pruner: str,
        config: Config,
        startup_trials: int,
        offset: int = 0,
        fixed: dict | None = None,
        run: str = "",
    ):
        self.tune_dir, self.space, self.storage_url, self.seed = Path(tune_dir), params, storage, seed
        self.sampler_name, self.pruner_name, self.config = sampler, pruner, config
        self.startup_trials, self.offset, self.fixed, self.run = startup_trials, offset, fixed or {}, run
        self.distributions = {p.name: distribution(p) for p in params}
        self.study = None  # opened at the first use, inside the run's locked directory
        self.params: dict = {}  # agent -> its trial's params, for each agent started
        self.told: set = set()  # agents whose trial is finished (told or pruned)

    # ---- the study ---------------------------------------------------------------------------
    def open(self):
        if self.study is None:
            self.study = open_study(self.storage_url, make_pruner(self.pruner_name, self.config))
        return self.study

    def _trial(self, g: int):
        return self.open().get_trials(deepcopy=False)[self.offset + g]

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

    def config_for(self, g: int, member: Config) -> Config | None:
        """Agent g's config, as it starts: its trial's params (asked now, or as a killed run asked).
        None where they break a rule of the config (an --eps-min above the --eps-start drawn, say):
        the trial fails, with the rule as its user attr "error", and the agent never trains."""
        study = self.open()
        trials = study.get_trials(deepcopy=False)
        number = self.offset + g
        if number < len(trials):
            params = dict(trials[number].params)  # asked before a kill the checkpoint did not see
        elif number == len(trials):
            params = self.ask(study, number)
        else:
            raise TrainingError(
                f"the study in {self.storage_url} has {len(trials)} trials; trial {number} cannot "
                f"be asked before the ones between"
            )
        try:
            config = validate(member.replace(**config_values(self.space, params)))
        except ConfigError as exc:
            self._fail(g, number, exc)
            return None
        self.params[g] = params
        return config

    def _fail(self, g: int, number: int, exc: ConfigError) -> None:
        self.told.add(g)
        ft = self.open().get_trials(deepcopy=False)[number]
        if ft.state.is_finished():  # failed before a kill: a replay
            return
        storage = self.study._storage
        attrs = {"error": " ".join(str(exc).split()), "agent": g, "seed": self.config.seeds[g], "env_steps": 0}
        for k, v in {**attrs, **({"run": self.run} if self.run else {})}.items():
            storage.set_trial_user_attr(ft._trial_id, k, v)
        self.study.tell(number, state=_optuna().trial.TrialState.FAIL)

    def ask(self, study, number: int) -> dict:
        study.sampler = make_sampler(self.sampler_name, self.seed, number, self.startup_trials, self.fixed)
        trial = study.ask(self.distributions)
        if trial.number != number:
            raise TrainingError(
                f"another writer added trials to {self.storage_url}: expected trial {number}, got {trial.number}"
            )
        return dict(trial.params)

    def _member(self, member: Config, number: int, params: dict) -> Config:
        try:
            return validate(member.replace(**config_values(self.space, params)))
        except ConfigError as exc:
            raise TrainingError(f"trial {number}'s params {params} break a rule of the config: {exc}") from None

    def report(self, rec: AgentRecord, score: float, may_prune: bool, wall: float) -> bool:
        """Agent `rec`'s evaluation at its env step scored `score`: its intermediate value. Whether
        the pruner stops it (decided once; a replay reads the decision back)."""
        optuna = _optuna()
        g, step = rec.index, int(rec.env_steps)
        ft = self._trial(g)
        key = f"prune@{step}"
        if ft.state.is_finished():  # told before a kill: a replay, nothing written again
            decision = _decision(ft.user_attrs.get(key, False))[0]
            if decision:
                self.told.add(g)
            return decision
        study, storage = self.open(), self.study._storage
        record = ft.user_attrs.get(key)
        if record is None:
            record = self._decide(study, ft, step, score) if may_prune else {"prune": False, "rungs": {}}
            storage.set_trial_user_attr(ft._trial_id, key, record)
        decision, rungs = _decision(record)
        for k, v in rungs.items():  # the pruner's own state, after the decision that holds it
            if ft.system_attrs.get(k) != v:
                storage.set_trial_system_attr(ft._trial_id, k, v)
        if step not in ft.intermediate_values:
            storage.set_trial_intermediate_value(ft._trial_id, step, float(score))
        if decision:
            self._attrs(ft._trial_id, rec, wall)
            study.tell(ft.number, state=optuna.trial.TrialState.PRUNED)
            self.told.add(g)
        return bool(decision)

    @staticmethod
    def _decide(study, ft, step: int, score: float) -> dict:
        """The pruner's decision at `step`, and the system attrs it would write (held back here)."""
        trial = copy.deepcopy(ft)
        trial.intermediate_values = {**trial.intermediate_values, step: float(score)}
        storage, held = study._storage, {}

        def hold(trial_id, key, value):
            if trial_id != ft._trial_id:
                raise TrainingError(f"the pruner wrote to trial id {trial_id} while judging trial {ft.number}")
            held[key] = value

        storage.set_trial_system_attr = hold  # shadows the method for this call only
        try:
            decision = bool(study.pruner.prune(study, trial))
        finally:
            del storage.set_trial_system_attr
        return {"prune": decision, "rungs": held}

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
            self.study.tell(ft.number, state=state.FAIL)
        else:
            self.study.tell(ft.number, float(rec.best_eval_score))

    def _attrs(self, trial_id: int, rec: AgentRecord, wall: float) -> None:
        storage = self.study._storage
        attrs = (
            ("agent", rec.index),
            ("seed", rec.seed),
            ("env_steps", int(rec.env_steps)),
            ("wall_s", round(wall - rec.started_wall_s, 3)),
            ("diverged", rec.diverged_at is not None),
            ("best_eval_env_steps", rec.best_eval_env_steps),
        )
        for k, v in attrs + ((("run", self.run),) if self.run else ()):
            storage.set_trial_user_attr(trial_id, k, v)

    # ---- checkpoints -------------------------------------------------------------------------
    def host_state(self) -> dict:
        return {"params": {str(g): p for g, p in sorted(self.params.items())}, "told": sorted(self.told)}

    def restore(self, saved: dict | None, agent_configs: list) -> dict:
        """The checkpoint's trials; returns {agent: config} of the agents it had started."""
        saved = saved or {"params": {}, "told": []}
        self.params = {int(g): p for g, p in saved["params"].items()}
        self.told = set(saved["told"])
        return {g: self._member(agent_configs[g], self.offset + g, p) for g, p in self.params.items()}


def _decision(record) -> tuple:
    """(prune, {system attr: value}) of a stored decision (a bare bool before the rungs were kept)."""
    if isinstance(record, dict):
        return bool(record["prune"]), dict(record.get("rungs", {}))
    return bool(record), {}
