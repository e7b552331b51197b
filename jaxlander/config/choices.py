"""The names a config may choose from, in one place for the fields, the rules and the CLI.

`ALGOS` names every TD target `--algo` may choose and whether it needs a target network. The
targets' functions (JAX) live in learn/losses.py; `jaxlander.register_td_target` adds a target to
both, so a config naming it validates here without importing JAX.
"""

from __future__ import annotations

TARGET_UPDATES = ("none", "hard", "soft")
LOSSES = ("mse", "huber")
EPS_SCHEDULES = ("exp", "linear")
EPS_DECAY_UNITS = ("episode", "update")
PRECISIONS = ("float32", "tf32", "bfloat16")
PRESET_NAMES = ("fast", "report")
SOLVED_BY = ("train", "eval")
PARAMS = ("best", "final")
# Hyperparameters that may differ between the agents of one population. They live in the agent
# state as arrays (learn.agent.HParams); the algorithm, target mode and ε unit become per-agent selectors.
VARIABLE_FIELDS = (
    "algo", "target_update", "target_period", "tau", "lr", "gamma",
    "eps_start", "eps_min", "eps_decay", "eps_decay_unit", "eps_decay_steps",
    "per_alpha", "per_beta", "per_beta_steps", "per_eps",
)

# --algo name -> whether the target needs a target network (learn/losses.py: the functions).
ALGOS: dict[str, bool] = {"dqn": False, "double_dqn": True}


def register_algo(name: str, needs_target_net: bool) -> None:
    """Make `name` a valid --algo (learn.losses.register_td_target calls it with the function)."""
    if name in ALGOS:
        raise ValueError(f"a TD target named {name!r} is already registered")
    ALGOS[name] = bool(needs_target_net)
