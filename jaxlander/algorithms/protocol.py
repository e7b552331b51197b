"""The algorithm protocol: a record of pure functions for ONE agent, which the runtime calls
without knowing the family (population/ vmaps and jits them, runtime/ checkpoints, evaluates and
exports through them). A family module declares itself in two halves:

- `config/families/<name>.py`, JAX-free: `DECLARATION = Declaration(name, algos={--algo names:
  needs a target net}, implementation="jaxlander.algorithms.<name>", param_count, hypers=(Hyper(
  "atoms", 51, "...", kind="static", type=int), Hyper("v_min", -100.0, "..."), ...), refuse, preset)`,
  and its module name in `config.families.BUILT_IN`. Its `Hyper`s become Config fields, flags,
  file keys, grid and tune axes (per_agent) or program splits (static); `refuse(config)` returns
  the one-line reason a flag does not apply (exit 2), e.g. `--loss` for C51.
- `algorithms/<name>.py`: `FAMILY = Family(name, build)`, `build(config, obs_dim, num_actions) ->
  Algorithm`. Per-agent hyperparameters are the arrays of `Algorithm.hparams(member_config)`; a
  state holds only arrays; `params(state)` is what greedy evaluation and export use (mean weights
  for a noisy net). A user's family: `jaxlander.register_algorithm(declaration, family)`.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple


class Metrics(NamedTuple):
    """What a learning call reports per agent: all () arrays, fetched by the host now and then."""

    loss: Any  # mean loss over this call's gradient steps (0 before learning starts)
    q_mean: Any  # mean expected Q(s, a) of the sampled minibatches (the divergence watch reads it)
    epsilon: Any  # ε of the actions returned (0 where the family does not explore by ε)
    learned: Any  # bool: gradient steps were taken
    finite: Any  # bool: every gradient step had a finite loss
    grad_steps: Any  # int: gradient steps taken so far


class Checkpointing(NamedTuple):
    """What a checkpoint does with a family's state (runtime/checkpoint.py writes every leaf)."""

    trim: Callable  # state -> state with its replay cut to the rows in use (before saving)
    untrim: Callable  # trimmed state (leaves from numpy) -> full-size state (after loading)
    learned: Callable  # state -> the tree of learned arrays a save checks finite
    meta: Callable  # state -> a JSON-able dict meta.json keeps (names of registry ids, capacity)
    restore: Callable  # (state, meta.json dict) -> state with ids mapped to this process's registry


class Algorithm(NamedTuple):
    """One family built for a config and an env: its pure functions for ONE agent.

    state: a pytree of arrays (vmapped, donated, saved leaf by leaf). rows (N, row_width): a vector
    step's replay rows (replay.write_rows), done (N,) bool, next_obs (N, obs_dim), active () bool.
    """

    family: str  # the family's name (config.families.Declaration.name)
    config: Any  # the Config it was built for (what its agents share; per-agent values are in hp)
    obs_dim: int
    num_actions: int
    hparams: Callable  # (single-agent Config) -> per-agent hyperparameters, a pytree of arrays
    init: Callable  # (key, hp) -> state
    step: Callable  # (state, rows, done, next_obs, active) -> (state, actions (N,) int32, Metrics)
    observe_act: Callable  # (state, rows, done, next_obs, active) -> (state, actions, epsilon ())
    learn: Callable  # (state, active) -> (state, Metrics): the gradient half of `step`
    act: Callable  # (state, obs (N, obs_dim)) -> (state, actions (N,) int32): exploring actions
    params: Callable  # state -> the params greedy evaluation and export use
    greedy: Callable  # (params, obs (..., obs_dim)) -> actions (...,) int32
    q_values: Callable  # (params, obs (..., obs_dim)) -> expected Q (..., num_actions) float32
    param_tree: Callable  # params -> nested dict of named arrays (export's npz)
    params_of_tree: Callable  # the inverse of param_tree
    checkpoint: Checkpointing
    export_meta: Callable  # (agent's Config) -> dict an export's policy.json carries (a support)
    fill: Callable | None = None  # (state, key) -> state whose replay is full of random rows (benchmarks)


class Family(NamedTuple):
    """A family's JAX half: `build(config, obs_dim, num_actions) -> Algorithm`; `adopt(obj)`, where
    given, makes the Algorithm of an object of the family's own (the DQN family: an algorithms.dqn.Agent)."""

    name: str
    build: Callable
    adopt: Callable | None = None
