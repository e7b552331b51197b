"""A trained agent as a policy: `jaxlander.load_policy(run_dir)` maps observations to actions.

Reading a run's checkpoint gives a stacked AgentState of the whole population, a Population and
an env spec: what training needs, not what using an agent needs. A `Policy` is one agent's
parameters with a jitted greedy forward pass, taking numpy observations (one or a batch) and
returning env actions (the env's action offset added), so it steps a Gymnasium env directly.

`params`: "final" is the newest checkpoint (the end of training once the run finished); "best" the
params of the agent's best evaluation during training (--eval-every), kept in that checkpoint.
Asking for "best" of an agent that has none (a run without evaluations, or an agent stopped before
its first) is a one-line PolicyError, never a silent substitute; the default (None) takes "best"
where an agent has it and "final" otherwise, and `Policy.params_source` says which.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxlander.config import Config, members
from jaxlander.envs.recipe import EnvRecipe
from jaxlander.envs.vector import EnvSpec
from jaxlander.errors import PolicyError
from jaxlander.algorithms import registry
from jaxlander.runtime import checkpoint, shards
from jaxlander.runtime.evaluation import best_params

PARAMS = ("best", "final")
POLICY_FILE, PARAMS_FILE, FORMAT = "policy.json", "params.npz", 1  # an export (api/export.py)


class Policy:
    """One trained agent: `policy(obs)` greedy env actions, `policy.q_values(obs)` its Q-values.

    obs is (obs_dim,) or (B, obs_dim); actions are an int or (B,) int array, Q-values
    (num_actions,) or (B, num_actions). `config` is the agent's own config (its seed and variant).
    """

    def __init__(self, algorithm, params, spec, config, index: int, params_source: str):
        self.algorithm, self.params, self.spec, self.config = algorithm, params, spec, config
        self.index, self.params_source = index, params_source
        self._q = jax.jit(algorithm.q_values)
        self._greedy = jax.jit(algorithm.greedy)

    @property
    def agent(self):
        """The policy's Algorithm (algorithms.protocol; the name `algorithm` is preferred)."""
        return self.algorithm

    def _batch(self, obs):
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1:] != (self.spec.obs_dim,) or obs.ndim not in (1, 2):
            raise PolicyError(
                f"expected observations of shape ({self.spec.obs_dim},) or (B, {self.spec.obs_dim}), got {obs.shape}"
            )
        return jnp.asarray(obs.reshape(-1, self.spec.obs_dim)), obs.ndim == 1

    def __call__(self, obs):
        batch, single = self._batch(obs)
        actions = np.asarray(self._greedy(self.params, batch)) + self.spec.action_start
        return int(actions[0]) if single else actions

    def q_values(self, obs) -> np.ndarray:
        batch, single = self._batch(obs)
        q = np.asarray(self._q(self.params, batch))
        return q[0] if single else q


def load_policies(run_dir, params: str | None = None) -> list:
    """Every agent of the run in `run_dir` as a Policy, in the run's order (one checkpoint read; a
    sharded study's are read from its shards' checkpoints, in study order)."""
    if params is not None and params not in PARAMS:
        raise PolicyError(f"params must be one of {', '.join(PARAMS)}, got {params!r}")
    if shards.is_study(run_dir):  # a sharded study: every shard's agents, under their study indices
        study = shards.open_study(run_dir)
        return sorted(
            (
                _with_index(p, study.agents[i][p.index])
                for i in range(study.n)
                for p in load_policies(study.shard_dir(i), params)
            ),
            key=lambda p: p.index,
        )
    loaded = checkpoint.load_latest(Path(run_dir))
    algorithm, final = loaded.population.algorithm, loaded.population.params(loaded.state)
    best = best_params(loaded.host_arrays, final)
    policies = []
    tuned = (loaded.host.get("trials") or {}).get("params", {})  # a tune's agents: each its trial's params
    for i, m in enumerate(members(loaded.config)):
        if str(i) in tuned:
            m = m.replace(**tuned[str(i)], max_live=0)
        has_best = best is not None and loaded.host["records"][i]["best_eval_mean"] is not None
        if params == "best" and not has_best:
            why = (
                "the run did not evaluate during training (--eval-every)"
                if best is None
                else "it stopped before its first evaluation"
            )
            raise PolicyError(f"agent {i} of {run_dir} has no best params ({why}); use params='final'")
        source = "best" if has_best and params != "final" else "final"
        stacked = best if source == "best" else final
        policies.append(Policy(algorithm, jax.tree.map(lambda x, i=i: x[i], stacked), loaded.spec, m, i, source))
    return policies


def _with_index(policy: Policy, index: int) -> Policy:
    policy.index = index
    return policy


def load_policy(run_dir, agent: int = 0, params: str | None = None) -> Policy:
    """Agent `agent` of the run in `run_dir` as a Policy; params "best", "final" or None (best if
    the run has it, else final). `run_dir` may also be the directory of `jaxlander export` (no run
    needed). Raises PolicyError or checkpoint.CheckpointError (one line)."""
    if is_export(run_dir):  # `jaxlander export`'s directory: one agent, its params by layer
        return load_export(run_dir)
    policies = load_policies(run_dir, params)
    if not 0 <= agent < len(policies):
        raise PolicyError(f"{run_dir} has agents 0 to {len(policies) - 1}, not {agent}")
    return policies[agent]


def is_export(path) -> bool:
    return (Path(path) / POLICY_FILE).is_file()


def load_export(path) -> Policy:
    """The Policy of an export directory (no run directory needed)."""
    path = Path(path)
    meta = json.loads((path / POLICY_FILE).read_text())
    if meta.get("format") != FORMAT:
        raise PolicyError(f"{path / POLICY_FILE} has format {meta.get('format')}; this jaxlander reads {FORMAT}")
    config = Config.from_dict(json.loads((path / "config.json").read_text()))
    env = meta["env"]
    spec = EnvSpec(env["env_id"], env["obs_dim"], env["num_actions"], env["action_start"], recipe=EnvRecipe.of(config))
    algorithm = registry.build(config, spec.obs_dim, spec.num_actions)
    a = algorithm
    template = jax.eval_shape(lambda k: a.param_tree(a.params(a.init(k, a.hparams(config)))), jax.random.PRNGKey(0))
    with np.load(path / PARAMS_FILE) as data:
        arrays = {k: data[k] for k in data.files}
    paths = jax.tree_util.tree_flatten_with_path(template["params"])[0]
    try:
        leaves = [arrays["/".join(k.key for k in p)] for p, _ in paths]
    except KeyError as exc:
        raise PolicyError(f"{path / PARAMS_FILE} lacks layer {exc}; it does not fit config.json") from None
    tree = {"params": jax.tree.unflatten(jax.tree.structure(template["params"]), leaves)}
    return Policy(algorithm, algorithm.params_of_tree(tree), spec, config, meta["agent"], meta["params"])
