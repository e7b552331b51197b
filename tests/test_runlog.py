"""The progress postfix: with agents that stop early (the total unknown), the agents still
training, each with its steps to its own stop, and no total or ETA on the bar."""

import numpy as np
from support import pinned_config

from jaxlander.runtime.records import AgentRecord
from jaxlander.runtime.runlog import ProgressBar, postfix


def records():
    recs = [AgentRecord(i, i, pinned_config(seeds=(i,))) for i in range(3)]
    recs[0].env_steps, recs[1].env_steps, recs[2].env_steps = 152_000, 300_000, 609_000
    recs[1].active = False  # solved and stopped
    return recs


def test_unknown_total_lists_the_agents_still_training_with_their_own_progress():
    text = postfix(records(), np.full(3, 0.5), 1000.0, by_index=True, each_to=1_000_000)
    assert "2/3 training" in text and "a0: 152k/1.00M" in text and "a2: 609k/1.00M" in text
    assert "a1" not in text


def test_known_total_keeps_every_agent():
    text = postfix(records(), np.full(3, 0.5), 1000.0, by_index=True)
    assert "a1: ep 0" in text


def test_the_bar_has_no_total_when_agents_stop_early():
    bar = ProgressBar.of(pinned_config(stop_when_solved=True), 3, 0, by_index=True)
    assert bar.bar.total is None and bar.each_to == 10_000
    bar.close()
    bar = ProgressBar.of(pinned_config(), 3, 0, by_index=True)
    assert bar.bar.total == 30_000
    bar.close()
