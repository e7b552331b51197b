"""The runs whose results must stay bit for bit what commit 6986649 produced (issue 11's refactor).

`python tests/identical_runs.py OUT` trains each case with the jaxlander it imports and copies its
config.json, episodes.csv, metrics.csv and summary.json to OUT/<case>/. The files under
tests/fixtures/identical/ were made this way by commit 6986649 (on the 2-core x86-64 CI machine,
jax 0.10.2). test_identical_results.py trains the same configs (read back from those config.json
files, so a retuned preset cannot move them) with today's code and compares.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from jaxlander.config import grid, preset

LOGS = ("config.json", "episodes.csv", "metrics.csv", "summary.json")
FIXTURES = Path(__file__).parent / "fixtures" / "identical"


def cases() -> dict:
    """name -> Config. LunarLander-v3 throughout except the compacted CartPole population."""
    report = preset("report", "double_dqn").replace(
        seeds=(0, 1), total_steps=3000, log_every=500, checkpoint_every=1000, keep_checkpoints=10, eval_episodes=2,
        stop_when_solved=True)
    fast = preset("fast", "double_dqn").replace(
        seeds=(0,), total_steps=8000, log_every=1000, checkpoint_every=2000, keep_checkpoints=10, eval_episodes=2,
        eval_every=0, solved_by="train")  # the preset as it was at 6986649, before its evaluations
    # A mixed report grid (DQN without a target net beside Double DQN) of 4 agents, 2 live at a time.
    max_live = grid(lambda algo: preset("report", algo),
                    dict(seeds=(0, 1), max_live=2, max_episodes=10, total_steps=3000, log_every=400,
                         checkpoint_every=400, keep_checkpoints=20, eval_episodes=2, buffer_size=100_000),
                    {"algo": ("dqn", "double_dqn")})
    # Six CartPole agents of two variants that stop at different times: compacted 6 -> 3 mid-run.
    compacted = preset("report", "double_dqn").replace(
        env_id="CartPole-v1", buffer_size=5000, learning_starts=100, batch_size=32, hidden=(32, 32),
        loss="huber", seeds=(0, 1, 2), total_steps=3000, max_episodes=90, log_every=400, checkpoint_every=400,
        keep_checkpoints=20, eval_episodes=3,
        variants=((("lr", 1e-3),), (("lr", 3e-3), ("target_update", "soft")),))
    return {"report": report, "fast": fast, "max_live": max_live, "compacted": compacted}


def main(out: str) -> None:
    from jaxlander.train import train

    for name, config in cases().items():
        run = Path(out) / "runs" / name
        train(config, out=run)
        dest = Path(out) / name
        dest.mkdir(parents=True, exist_ok=True)
        for f in LOGS:
            shutil.copy(run / f, dest / f)
        print(name, "done", flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
