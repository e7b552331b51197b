"""The DQN family's declaration: `--algo dqn` (max over the bootstrap net) and `--algo double_dqn`
(the online net selects, the target net evaluates), and every name `register_td_target` adds. Its
network is the MLP of `--hidden`, optionally dueling; it has no hyperparameters of its own."""

from __future__ import annotations

from jaxlander.config.families import Declaration


def mlp_param_count(config, obs_dim: int, num_actions: int, outputs_per_action: int = 1) -> int:
    """Weights and biases of the MLP obs_dim -> hidden... -> num_actions x outputs_per_action; a
    dueling head adds its value stream (outputs_per_action values)."""
    widths = [obs_dim, *config.hidden, num_actions * outputs_per_action]
    count = sum((a + 1) * b for a, b in zip(widths[:-1], widths[1:]))
    if config.dueling:
        count += (config.hidden[-1] + 1) * outputs_per_action
    return count


def mlp_description(config, obs_dim: int, num_actions: int) -> str:
    """'a 8 → 128 → 128 → 4 ReLU MLP Q-network[ with a dueling head]' (an export's model card)."""
    widths = " → ".join(str(n) for n in (obs_dim, *config.hidden, num_actions))
    return f"a {widths} ReLU MLP Q-network{' with a dueling head' if config.dueling else ''}"


def _preset(name: str, algo: str) -> dict:
    # The report's DQN has no target network; its Double DQN copies it every 100 steps.
    return {"target_update": "none" if algo == "dqn" else "hard"} if name == "report" else {}


DECLARATION = Declaration(
    name="dqn",
    algos={"dqn": False, "double_dqn": True},
    implementation="jaxlander.algorithms.dqn",
    param_count=mlp_param_count,
    preset=_preset,
    network=mlp_description,
    summary="DQN and Double DQN (scalar TD targets; jaxlander.register_td_target adds one)",
)
