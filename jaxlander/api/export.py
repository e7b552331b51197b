"""`jaxlander export RUN_DIR OUT`: one trained agent as a small directory that needs no run.

A run's checkpoint holds the whole population's state, its replay buffer included (76 MB for a full
1M buffer), and reading it needs jaxlander and the run directory. An export holds one agent's
params only, by named layer (`Dense_0/kernel`, `Dense_0/bias`, ... in flax's order, float32) in
`params.npz`, which numpy, PyTorch or any framework reads without jaxlander; `config.json` (the
agent's own config, env recipe included); `policy.json` (the env's spaces and where the params came
from); and a model card `README.md` (the env, the algorithm, the evaluation table, the command that
made it). `jaxlander.load_policy(OUT)` reads it back to the same actions. npz rather than
safetensors: numpy alone reads it, and safetensors is one more dependency for the same arrays.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import jax
import numpy as np

from jaxlander.api.trained import FORMAT, PARAMS_FILE, POLICY_FILE, Policy, load_policy
from jaxlander.config import describe, families
from jaxlander.errors import PolicyError


def layer_arrays(policy: Policy) -> dict:
    """{"Dense_0/kernel": (in, out) float32, "Dense_0/bias": (out,), ...}: the agent's params by name."""
    tree = policy.algorithm.param_tree(policy.params)
    flat = jax.tree_util.tree_flatten_with_path(tree["params"])[0]
    return {"/".join(k.key for k in path): np.asarray(leaf, np.float32) for path, leaf in flat}


def export(run_dir, out, agent: int = 0, params: str | None = None, command: str | None = None) -> Path:
    """Write agent `agent` of `run_dir` (params "best", "final" or None as load_policy) to the new
    directory `out`; returns it."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise PolicyError(f"{out} already exists and is not empty; choose a new directory")
    policy = load_policy(run_dir, agent, params)
    arrays = layer_arrays(policy)
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / PARAMS_FILE, **arrays)
    (out / "config.json").write_text(json.dumps(policy.config.to_dict(), indent=2) + "\n")
    spec = policy.spec
    meta = {
        "format": FORMAT,
        "agent": policy.index,
        "params": policy.params_source,
        "run": str(run_dir),
        "env": {
            "env_id": spec.env_id,
            "obs_dim": spec.obs_dim,
            "num_actions": spec.num_actions,
            "action_start": spec.action_start,
        },
        "layers": sorted({k.split("/")[0] for k in arrays}),
        **policy.algorithm.export_meta(policy.config),  # what reading the params needs (a support)
    }
    (out / POLICY_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    (out / "README.md").write_text(model_card(policy, Path(run_dir), arrays, command))
    return out


def model_card(policy: Policy, run_dir: Path, arrays: dict, command: str | None) -> str:
    """The README.md of an export: env, algorithm, evaluation table, the command that made it."""
    c, spec = policy.config, policy.spec
    row = None
    summary = run_dir / "summary.json"
    if summary.is_file():
        agents = json.loads(summary.read_text()).get("agents", [])
        row = next((a for a in agents if a.get("agent") == policy.index), None)
    fmt = lambda v: "none" if v is None else (f"{v:.1f}" if isinstance(v, float) else f"{v:,}")
    table = [
        "| env steps | episodes | solved at episode | eval mean ± std | best eval (env step) |",
        "| ---: | ---: | ---: | ---: | ---: |",
    ]
    if row is not None:
        table.append(
            f"| {row['env_steps']:,} | {row['episodes']} | "
            f"{'not solved' if row['solved_episode'] is None else row['solved_episode']} | "
            f"{fmt(row['eval_mean'])} ± {fmt(row['eval_std'])} | {fmt(row.get('best_eval_mean'))} "
            f"({fmt(row.get('best_eval_env_steps'))}) |"
        )
    size = sum(a.nbytes for a in arrays.values())
    made = command or f"jaxlander export {shlex.quote(str(run_dir))} OUT"
    return "\n".join(
        [
            f"# {c.algo} agent for {spec.env_id}",
            "",
            f"Trained with jaxlander ({describe(c) or c.algo}, seed {c.seeds[0]}, preset "
            f"{c.preset}): {families.of(c.algo).network(c, spec.obs_dim, spec.num_actions)}, "
            f"greedy actions argmax_a Q(obs, a)"
            f"{f' + {spec.action_start}' if spec.action_start else ''}.",
            "",
            f"- env: `{spec.env_id}`" + (f" with kwargs `{c.env_kwargs}`" if c.env_kwargs != "{}" else ""),
            f"- params: `{PARAMS_FILE}` ({size / 1024:.0f} KB float32, {policy.params_source} params of agent "
            f"{policy.index}), layers {', '.join(sorted({k.split('/')[0] for k in arrays}))}",
            "- config: `config.json` (the agent's own)",
            "",
            "## Evaluation (from the run's summary.json)",
            "",
            *table,
            "",
            "## How it was made",
            "",
            "```bash",
            "jaxlander train --config config.json   # this agent's training run (its seed, its variant)",
            made,
            "```",
            "",
            "Load it with `jaxlander.load_policy(DIR)`, or with numpy alone (see jaxlander's README, "
            '"Handing on a trained agent").',
            "",
        ]
    )
