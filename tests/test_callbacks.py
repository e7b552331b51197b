"""train(config, callbacks=[...]): user code sees every episode, log point and checkpoint, and can stop
an agent or the run; a run stopped by a callback resumes exactly."""

import csv
import json

import pytest
from support import pinned_config
from test_resume import assert_same_run, rewind

from jaxlander import Callback
from jaxlander.api.training import resume, train
from jaxlander.config import Execution

pytestmark = pytest.mark.slow  # each test trains a run

CFG = pinned_config(
    env_id="CartPole-v1",
    buffer_size=2000,
    learning_starts=100,
    batch_size=32,
    hidden=(16,),
    seeds=(0, 1),
    total_steps=1200,
    log_every=300,
)
CHECKPOINTS = Execution(checkpoint_every=300, keep_checkpoints=20)


class Recorder(Callback):
    def __init__(self):
        self.episodes, self.logs, self.checkpoints = [], [], []

    def on_episode(self, run, episode):
        self.episodes.append(episode)

    def on_log(self, run):
        self.logs.append([(a.agent, a.env_steps, dict(a.metrics)) for a in run.agents])

    def on_checkpoint(self, run, path):
        self.checkpoints.append((path.name, run.env_steps))


def test_hooks_see_what_the_logs_hold(tmp_path):
    rec = Recorder()
    result = train(CFG, out=tmp_path / "run", callbacks=[rec], execution=CHECKPOINTS)
    with open(tmp_path / "run" / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(e.agent, e.episode, e.env_steps, f"{e.ret:.3f}") for e in rec.episodes] == [
        (int(r["agent"]), int(r["episode"]), int(r["env_steps"]), r["return"]) for r in rows
    ]
    # A metrics row per live agent at each log point (every 300 steps), as metrics.csv holds them.
    assert [[(a, s) for a, s, _ in log] for log in rec.logs] == [[(0, s), (1, s)] for s in (300, 600, 900, 1200)]
    with open(tmp_path / "run" / "metrics.csv", newline="") as f:
        metrics = list(csv.DictReader(f))
    assert [int(m["grad_steps"]) for m in metrics] == [log[a][2]["grad_steps"] for log in rec.logs for a in (0, 1)]
    # Every checkpoint, the final one included, with the run's total env steps at that moment.
    assert rec.checkpoints == [
        ("ckpt-000000000300", 600),
        ("ckpt-000000000600", 1200),
        ("ckpt-000000000900", 1800),
        ("ckpt-000000001200", 2400),
    ]
    assert sum(a["episodes"] for a in result.summary["agents"]) == len(rec.episodes)


class StopAgentAfter(Callback):
    """Stop agent `agent` once it has played `episodes` episodes; stop the run at `run_steps`."""

    def __init__(self, agent, episodes, run_steps=None):
        self.agent, self.episodes, self.run_steps = agent, episodes, run_steps

    def on_episode(self, run, episode):
        if episode.agent == self.agent and episode.episode >= self.episodes:
            run.stop_agent(self.agent)

    def on_log(self, run):
        if self.run_steps is not None and run.env_steps >= self.run_steps:
            run.stop()


def test_a_callback_stops_one_agent_and_the_other_trains_on(tmp_path):
    result = train(CFG, out=tmp_path / "run", callbacks=[StopAgentAfter(agent=1, episodes=5)], execution=CHECKPOINTS)
    a0, a1 = result.summary["agents"]
    assert a1["episodes"] == 5 and a1["env_steps"] < CFG.total_steps
    assert a0["env_steps"] == CFG.total_steps
    alone = train(CFG.replace(seeds=(0, 1)), execution=CHECKPOINTS)
    assert result.agents[0].returns == alone.agents[0].returns  # stopping one agent changes nothing else


def test_a_callback_stops_the_run_which_still_finishes(tmp_path):
    result = train(
        CFG,
        out=tmp_path / "run",
        callbacks=[StopAgentAfter(agent=-1, episodes=0, run_steps=1200)],
        execution=CHECKPOINTS,
    )
    assert [a["env_steps"] for a in result.summary["agents"]] == [600, 600]
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["env_steps"] == 1200


def test_a_run_stopped_by_a_callback_resumes_exactly(tmp_path):
    """Resumed from a checkpoint before the callback stopped agent 1, and from one after."""
    stop = StopAgentAfter(agent=1, episodes=20)
    result = train(CFG, out=tmp_path / "run", callbacks=[stop], execution=CHECKPOINTS)
    stopped_at = result.summary["agents"][1]["env_steps"]
    assert 300 < stopped_at < 900
    for keep in (300, 900):
        rewind(tmp_path / "run", tmp_path / f"copy{keep}", keep_step=keep)
        resume(tmp_path / f"copy{keep}", callbacks=[stop])
        assert_same_run(tmp_path / "run", tmp_path / f"copy{keep}")


def test_views_are_read_only(tmp_path):
    class Meddler(Callback):
        def on_log(self, run):
            with pytest.raises(TypeError):
                run.agents[0].metrics["loss"] = 0.0
            with pytest.raises(AttributeError):
                run.agents[0].env_steps = 0

    train(CFG.replace(total_steps=300), callbacks=[Meddler()], execution=CHECKPOINTS)
