"""Run configuration: one frozen dataclass, the presets, and validation.

Every field is a flat CLI flag of the same name (``lr`` -> ``--lr``, ``batch_size`` -> ``--batch-size``).
The docstring under each field is its ``--help`` text.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import textwrap
from dataclasses import dataclass
from typing import Any, Literal, Optional, Tuple

from jaxlander.config import families
from jaxlander.config.choices import ALGOS, PRESET_NAMES, SHAPE_FIELDS, VARIABLE_FIELDS, relevant, static_hypers
from jaxlander.config.execution import Execution, split_legacy
from jaxlander.config.rules import check_one
from jaxlander.errors import ConfigError


@dataclass(frozen=True)
class Config:
    """Everything that decides a training run's results (how it runs is an execution.Execution).
    The defaults are the `fast` preset's learner; the preset adds its evaluation-based stop
    (FAST_EVALUATION)."""

    env_id: str = "LunarLander-v3"
    """Gymnasium env id; needs a flat Box observation space and a Discrete action space. `MODULE:Id`
    imports MODULE (from the working directory too) first, as gymnasium.make does; with --env-fn
    it only names the env."""
    env_imports: Tuple[str, ...] = ()
    """Modules to import before the env is made (in env worker processes too), such as one that
    registers your env with gymnasium.register; looked up on sys.path and in the working directory."""
    imports: Tuple[str, ...] = ()
    """Modules to import before anything else, such as one of yours that registers an algorithm
    with jaxlander.register_algorithm (`--import mymodule --algo mine`); looked up on sys.path and
    in the working directory. config.json records them, so every process of a run, a resume,
    `evaluate`, `export` and load_policy import them again."""
    env_kwargs: str = "{}"
    """Keyword arguments of the env's constructor, a JSON object: `gym.make(env_id, **kwargs)`, or
    the --env-fn function's (the library also takes a dict; an experiment file a table)."""
    env_fn: Optional[str] = None
    """MODULE:FUNCTION that returns the env (a gymnasium.Env, wrappers included), called with
    --env-kwargs instead of gym.make(--env-id). The library's train(config, env_fn=callable) sets it."""
    algo: str = "double_dqn"
    """TD target: `dqn` (max over the bootstrap net) or `double_dqn` (online selects, target evaluates),
    or any target added with jaxlander.register_td_target."""
    target_update: Literal["none", "hard", "soft"] = "hard"
    """`none` bootstraps from the online net (the report's DQN); `hard` copies every --target-period
    gradient steps; `soft` is Polyak averaging with --tau every gradient step."""
    target_period: int = 100
    """Gradient steps between hard target copies."""
    tau: float = 0.005
    """Polyak rate of soft target updates, in (0, 1]."""
    loss: Literal["mse", "huber"] = "mse"
    """TD loss: squared error (the report's) or Huber with delta 1."""
    lr: float = 1e-3
    """Adam learning rate."""
    gamma: float = 0.99
    """Discount factor in [0, 1]."""
    batch_size: int = 64
    """Minibatch size of each gradient step."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions, per agent."""
    hidden: Tuple[int, ...] = (128, 128)
    """Hidden layer widths of the Q-network MLP (ReLU, linear output)."""
    precision: Literal["float32", "tf32", "bfloat16"] = "float32"
    """Matmul precision: `float32` (full float32 on every backend; on a GPU TF32 is turned off),
    `tf32` (TF32 matmuls where the GPU has them; float32 on a CPU) or `bfloat16` (bf16 matmul
    inputs; params, accumulation and Adam stay float32). See jaxlander/learn/precision.py."""
    max_grad_norm: Optional[float] = None
    """Clip gradients to this global norm; unset means no clipping."""
    dueling: bool = False
    """Dueling Q-head (Wang et al. 2016): a value and an advantage stream, Q = V + A - mean(A)."""
    n_step: int = 1
    """Rewards each TD target sums before it bootstraps (n-step returns; never across an episode end)."""
    prioritized: bool = False
    """Proportional prioritized replay (Schaul et al. 2016), with importance weights in the loss."""
    per_alpha: float = 0.6
    """Priority exponent (--prioritized): a row is drawn with probability p^alpha / sum p^alpha."""
    per_beta: float = 0.4
    """Initial importance-weight exponent (--prioritized), annealed linearly to 1."""
    per_beta_steps: int = 100_000
    """Env steps (per agent) over which --per-beta is annealed to 1."""
    per_eps: float = 1e-6
    """Added to each absolute TD error to give a row's priority p, so that no row's is 0 (--prioritized)."""
    eps_schedule: Literal["exp", "linear"] = "exp"
    """Exploration schedule: multiplicative decay (`exp`) or linear over env steps (`linear`)."""
    eps_start: float = 1.0
    """Initial exploration rate."""
    eps_min: float = 0.01
    """Final exploration rate."""
    eps_decay: float = 0.996
    """Multiplicative decay per --eps-decay-unit (`exp` schedule)."""
    eps_decay_unit: Literal["episode", "update"] = "update"
    """What one multiplicative decay is applied per: a finished episode or a gradient step."""
    eps_decay_steps: int = 50_000
    """Env steps (per agent) over which the `linear` schedule goes from --eps-start to --eps-min."""
    learning_starts: int = 64
    """Transitions in the buffer before gradient steps begin (at least --batch-size)."""
    updates_per_step: int = 4
    """Gradient steps per vector-env step (run inside one jitted call by lax.scan)."""
    num_envs: int = 4
    """Gymnasium sub-envs per agent."""
    overlap: bool = False
    """Dispatch each vector step's gradient steps before stepping the envs, so envs and learner run
    at once. Actions still come from the freshest params; the minibatches are drawn from the buffer
    as it was before the newest vector step (a one-step lag in the replay pool)."""
    seeds: Tuple[int, ...] = (0,)
    """One agent per seed, trained together in one vmapped program."""
    max_live: int = 0
    """Train at most this many agents at once (0: all). When one stops, the next waiting agent
    (in population order) starts in its place, so a sweep larger than this keeps the vmapped
    program full instead of shrinking as its agents finish. Each agent trains as it would alone."""
    total_steps: int = 1_000_000
    """Stop each agent after this many env steps."""
    max_episodes: Optional[int] = None
    """Stop each agent after this many episodes; unset means no episode limit."""
    stop_when_solved: bool = True
    """Stop each agent once the mean return of its last 100 episodes reaches --solved-threshold."""
    solved_threshold: Optional[float] = None
    """Return that counts as solved (--solved-by). Unset: the env's own reward_threshold (200 for
    LunarLander-v3, 475 for CartPole-v1), filled in when training starts; an env without one then
    never counts as solved."""
    eval_episodes: int = 100
    """Greedy evaluation episodes per agent at the end of training (0 skips it)."""
    eval_every: int = 0
    """Env steps (per agent) between greedy evaluations during training, on evaluation envs of the
    agent's own (their own seeds, so training is unchanged); the best params are kept. 0: none."""
    eval_starts: int = 0
    """Env steps (per agent) before the first evaluation during training: evaluations run at the
    multiples of --eval-every from here on, each on the start states it would have had anyway."""
    eval_during_episodes: int = 10
    """Greedy episodes of each evaluation during training (--eval-every)."""
    solved_by: Literal["train", "eval"] = "train"
    """What counts as solved: `train`, the mean of the last 100 training episodes; `eval`, the score
    (--eval-lcb-z) of a greedy evaluation during training (needs --eval-every), each reaching
    --solved-threshold."""
    eval_lcb_z: float = 0.0
    """Score each evaluation during training by its mean minus this many standard errors (a lower
    confidence bound: std / sqrt(episodes - 1) each), for the best params and for --solved-by eval.
    0: the plain mean. A lander that sometimes crashes has a wide spread, so its few lucky episodes
    neither stop it nor become its best."""
    params: Literal["best", "final"] = "best"
    """The params the final evaluation's eval_mean reports: `best` (the best evaluation during
    training, where an agent has one) or `final`; final_eval_mean is always the final params'."""
    log_every: int = 5_000
    """Env steps (per agent) between rows of metrics.csv."""
    preset: str = "fast"
    """The preset this config started from (`fast` or `report`); explicit flags override it."""
    variants: Tuple[Tuple[Tuple[str, Any], ...], ...] = ()
    """Per-agent overrides of VARIABLE_FIELDS, as ((name, value), ...) per variant: the population
    trains every variant with every seed. Empty means one variant, this config itself. The CLI
    fills it from flags given several values (a grid)."""
    agent_subset: Tuple[int, ...] = ()
    """The agents of the study (the members of this config without this field) that this run
    trains, by study index: a shard (--shards, --shard; see jaxlander/runtime/shards.py). Empty: all."""
    algo_options: Tuple[Tuple[str, Any], ...] = ()
    """The algorithm families' own hyperparameters (config/families) that differ from their
    defaults, as sorted (name, value) pairs; each reads as a field, `config.atoms`, and is set as
    one, `config.replace(atoms=21)`, `--atoms 21`, `atoms = 21` in a file."""

    def __getattr__(self, name):
        # Only names that are not fields land here: a family's hyperparameter reads as a field.
        if name in families.HYPERS:
            return dict(self.__dict__.get("algo_options", ())).get(name, families.hyper_default(name))
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __post_init__(self):
        options = {str(k): v for k, v in self.algo_options}  # canonical: sorted, defaults left out
        object.__setattr__(
            self,
            "algo_options",
            tuple(
                sorted((k, v) for k, v in options.items() if k not in families.HYPERS or v != families.hyper_default(k))
            ),
        )
        # env_kwargs is kept as canonical JSON (sorted keys) so the Config stays hashable and
        # compares by value; a dict (the library, a file's table) is written so here.
        kwargs = self.env_kwargs
        if isinstance(kwargs, str):
            try:
                kwargs = json.loads(kwargs)
            except ValueError:
                return  # rules.py reports it in one line
        if isinstance(kwargs, dict):
            try:
                object.__setattr__(self, "env_kwargs", json.dumps(kwargs, sort_keys=True))
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"--env-kwargs must be JSON-serializable: {exc}") from None
        for name in ("env_imports", "imports"):
            value = getattr(self, name)
            if isinstance(value, (list, str)):
                object.__setattr__(self, name, (value,) if isinstance(value, str) else tuple(value))

    def replace(self, **changes) -> "Config":
        options = {k: changes.pop(k) for k in list(changes) if k in families.HYPERS}
        if options:
            changes["algo_options"] = tuple({**dict(changes.get("algo_options", self.algo_options)), **options}.items())
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """The config as config.json holds it: every field, and the hyperparameters of its families
        (each its own key, defaults included) in place of `algo_options`."""
        d = dataclasses.asdict(self)
        del d["algo_options"]
        if not d["imports"]:  # written only where given, so every config.json before --import reads the same
            del d["imports"]
        names = [f for v in variant_configs(self) for f in families.hypers_of(v.algo)] + [
            k for k, _ in self.algo_options
        ]
        d.update({name: getattr(self, name) for name in dict.fromkeys(names)})
        try:
            d["env_kwargs"] = json.loads(self.env_kwargs)  # a JSON object in config.json, not a string in it
        except ValueError:
            pass
        return d

    @property
    def env_kwargs_dict(self) -> dict:
        """env_kwargs as a dict."""
        return json.loads(self.env_kwargs)

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        """The config of `d` (a config.json). The run-layout keys a config.json held before
        Execution (execution.RUN_FIELDS) are left out: they never decided a result."""
        d, _ = split_legacy(d)
        families.import_modules(d.get("imports", ()))  # a family of the user's: its algo and keys exist after
        names = {f.name for f in dataclasses.fields(cls)} | set(families.HYPERS)
        unknown = set(d) - names
        if unknown:
            raise ConfigError(f"unknown config keys: {', '.join(sorted(unknown))}")
        d = dict(d)
        for key in ("hidden", "seeds", "agent_subset", "env_imports", "imports"):
            if key in d:
                d[key] = tuple(d[key])
        if "variants" in d:
            d["variants"] = tuple(tuple((str(k), v) for k, v in variant) for variant in d["variants"])
        options = {k: d.pop(k) for k in list(d) if k in families.HYPERS}
        d["algo_options"] = tuple(
            (str(k), tuple(v) if isinstance(v, list) else v) for k, v in d.get("algo_options", ())
        )
        return cls(**d).replace(**options)


families.CONFIG_FIELDS.update(f.name for f in dataclasses.fields(Config))


def differing_fields(config: Config, saved: Config) -> list:
    """The fields in which `config` differs from `saved`, a run's config.json, as a resume or a
    rerun compares them: an unset --solved-threshold matches the one its run resolved at its start
    (the env's reward_threshold)."""
    ours, theirs = config.to_dict(), saved.to_dict()
    if ours["solved_threshold"] is None:
        ours["solved_threshold"] = theirs["solved_threshold"]
    return [k for k in ours if ours[k] != theirs.get(k)]


def variant_configs(c: Config) -> list:
    """One Config per variant (all seeds, no variants of its own). A variant of another family
    than the config's own leaves out the hyperparameters of the config's family that its own
    family does not declare (a `--algo dqn c51` grid's DQN agent has no atoms)."""
    if not c.variants:
        return [c]
    base_own = set(families.hypers_of(c.algo))
    out = []
    for v in c.variants:
        member = c.replace(variants=(), **dict(v))
        own = set(families.hypers_of(member.algo))
        foreign = {k for k, _ in member.algo_options if k in base_own and k not in own}
        if foreign:
            member = dataclasses.replace(
                member, algo_options=tuple((k, x) for k, x in member.algo_options if k not in foreign)
            )
        out.append(member)
    return out


def members(c: Config) -> list:
    """The population's agents in order, variant-major: one single-seed Config each (only those of
    `c.agent_subset` where it is set)."""
    every = [v.replace(seeds=(s,), agent_subset=()) for v in variant_configs(c) for s in c.seeds]
    return [every[g] for g in c.agent_subset] if c.agent_subset else every


def varied(c: Config) -> list:
    """The VARIABLE_FIELDS whose values differ between the variants, in VARIABLE_FIELDS order."""
    vs = variant_configs(c)
    return [f for f in VARIABLE_FIELDS if len({getattr(v, f) for v in vs}) > 1]


def describe(c: Config, fields=None) -> str:
    """A short label of a variant, e.g. `double_dqn hard 200`, for logs and figures."""
    fields = VARIABLE_FIELDS if fields is None else fields
    return " ".join(f"{f}={getattr(c, f)}" for f in fields if relevant(c, f))


FAST_EVALUATION = dict(eval_every=10_000, eval_starts=50_000, eval_during_episodes=30, solved_by="eval", eval_lcb_z=2.0)
"""What the fast preset adds to the Config defaults: evaluation during training decides its stop."""


def preset(name: str, algo: str = "double_dqn") -> Config:
    """The named preset for `algo`.

    `report`: the research report's Keras settings. Its DQN has no target network; its Double DQN
    copies the target every 100 steps.
    `fast`: tuned to solve LunarLander-v3 in few env steps (see BENCHMARKS.md for what and why).
    """
    if name not in PRESET_NAMES:
        raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(PRESET_NAMES)}")
    if algo not in ALGOS:
        raise ConfigError(
            f"unknown algo {algo!r} (--algo); choose one of {', '.join(ALGOS)} "
            f"(a module of yours that registers one: --import MODULE)"
        )
    own = families.of(algo).preset(name, algo)  # what the algorithm's family sets on top of the preset
    report = Config(
        algo=algo,
        target_update="hard",
        target_period=100,
        loss="mse",
        lr=1e-3,
        gamma=0.99,
        batch_size=64,
        buffer_size=1_000_000,
        hidden=(128, 128),
        eps_schedule="exp",
        eps_start=1.0,
        eps_min=0.01,
        eps_decay=0.996,
        eps_decay_unit="update",
        learning_starts=64,
        updates_per_step=1,
        num_envs=1,
        eval_every=0,
        solved_by="train",
        preset="report",
    )
    if name == "report":
        return report.replace(**own)
    # fast: the report's learner on 4 envs with 4 gradient steps per vector step (the same replay
    # ratio), and a target net for DQN too (BENCHMARKS.md, "How the fast preset was chosen"). It
    # stops by evaluation: every 10,000 env steps from 50,000 on, 30 greedy episodes
    # (none of seeds 0-9 lands before 60,000), and an agent stops
    # once their mean less 2 standard errors reaches 200; its best params are those of the best
    # such bound. The Config defaults are this preset's learner without the evaluations, so that a
    # config.json without evaluation fields reads as the run it was (tests/test_identical_results.py).
    return Config(algo=algo, **FAST_EVALUATION).replace(**own)


def check_run(config: Config, execution: Execution | None = None, saved: dict | None = None):
    """The one entry point of validation, before anything starts: `config` (validate: its grid, its
    shard, each member's rules), `execution` resolved (its fields left unset from `saved`, a run's
    execution.json, else the defaults) and checked, and the rules across the two. Returns
    (config, resolved execution); raises ConfigError naming the flag. Pure: `train`, `resume` and
    the study entries call it first, so the library and the CLI refuse the same input in one line.
    What the machine can hold (system.memory) and where it runs (system.placement) are checked
    where the machine is known."""
    execution = (execution or Execution()).resolved(saved)
    if execution.async_envs and execution.env_workers:
        raise ConfigError(
            "--env-workers steps the envs in processes of its own; it cannot be combined with --async-envs"
        )
    return validate(config), execution


def validate(c: Config) -> Config:
    """Return `c` if it can be trained; raise ConfigError with a one-line reason otherwise (each
    config's own rules are in rules.py; this checks a shard's agents, a grid's variants, then
    each member). Imports `c.imports` first: they may register the algorithm it names."""
    families.import_modules(c.imports)
    study = len(c.seeds) * max(1, len(c.variants))  # agent_subset indexes the study's agents
    if not (list(c.agent_subset) == sorted(set(c.agent_subset)) and all(0 <= g < study for g in c.agent_subset)):
        raise ConfigError(
            f"agent_subset must list distinct agents 0-{study - 1} in increasing order, got {list(c.agent_subset)}"
        )
    if not c.variants:
        return check_one(c)
    seen = set()
    variable = VARIABLE_FIELDS + SHAPE_FIELDS + static_hypers()  # the last two: another program (config/programs.py)
    for variant in c.variants:
        names = [k for k, _ in variant]
        bad = sorted(set(names) - set(variable))
        if bad:
            raise ConfigError(f"a population cannot vary {', '.join(bad)}; only {', '.join(variable)}")
        if len(set(names)) != len(names):
            raise ConfigError(f"variant {dict(variant)} names a field twice")
        key = tuple(sorted(variant, key=lambda kv: kv[0]))
        if key in seen:
            raise ConfigError(f"variant {dict(variant)} is listed twice")
        seen.add(key)
    for v in variant_configs(c):
        try:
            check_one(v)
        except ConfigError as exc:
            raise ConfigError(f"variant {describe(v)}: {exc}") from None
    return c


def field_docs(cls=Config) -> dict:
    """Map each field of `cls` to the docstring written under it (the CLI help text)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs
