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


def test_a_wide_population_shows_the_agents_training_first():
    """A tune of 12 trials under --max-live 2: the first 8 stopped, 8 and 9 in slots, 10 and 11
    waiting. The 8 agents shown start with those training, not with the first 8 records."""
    recs = [AgentRecord(i, i, pinned_config(seeds=(i,))) for i in range(12)]
    for r in recs[:8]:
        r.active = False
    eps = np.full(12, np.nan)
    eps[[8, 9]] = 0.5
    text = postfix(recs, eps, 100.0, by_index=True)
    shown = [p.split(":")[0] for p in text.split(" | ")[2:]]
    assert shown == ["a8", "a9", "a10", "a11", "a0", "a1", "a2", "a3", "... 4 more"], text
    assert "a8: ep 0 ε 0.50" in text and "a10: waiting" in text


def test_the_bar_has_no_total_when_agents_stop_early():
    bar = ProgressBar.of(pinned_config(stop_when_solved=True), 3, 0, by_index=True, plain=False)
    assert bar.bar.total is None and bar.each_to == 10_000
    bar.close()
    bar = ProgressBar.of(pinned_config(), 3, 0, by_index=True, plain=False)
    assert bar.bar.total == 30_000
    bar.close()


# ---- one rate, integer counts, waiting agents, plain lines off a terminal, the end line ----


def test_counts_are_integers_and_waiting_agents_say_so():
    from jaxlander.runtime.runlog import count

    assert [count(4), count(999), count(1_300), count(20_000), count(1_000_000)] == [
        "4",
        "999",
        "1.30k",
        "20.0k",
        "1.00M",
    ]
    recs = records()
    recs[1].active = True  # waiting for a slot (--max-live): no ε of its own yet
    recs[0].env_steps = 4
    text = postfix(recs, np.array([0.5, np.nan, 0.5]), 921.4, by_index=True, each_to=20_000)
    assert text.startswith("921 env steps/s | 2/3 training, 1 waiting | a0: 4/20.0k ep 0 ε 0.50 | a1: waiting")
    assert "nan" not in text and "4.00" not in text


def test_the_bar_shows_one_rate(capsys):
    import io

    stream = io.StringIO()
    stream.isatty = lambda: True
    bar = ProgressBar(100, 0, by_index=True, stream=stream)
    recs = records()
    bar.last_postfix = -1.0
    bar.update(4, recs, np.full(3, 0.5), 786.0)
    bar.bar.refresh()
    bar.close()
    shown = stream.getvalue().split("\r")[-1]
    assert "train 4/100 env steps | 786 env steps/s" in shown
    assert shown.count("/s") == 1 and "step/s" not in shown and "4.00" not in shown


def test_plain_lines_when_stderr_is_not_a_terminal(monkeypatch):
    import io

    from jaxlander.runtime import runlog

    stream = io.StringIO()  # not a terminal
    bar = ProgressBar(30_000, 0, by_index=True, stream=stream)
    assert bar.plain and bar.bar is None
    clock = iter([0.0, 1.0, 11.0, 12.0, 25.0])
    monkeypatch.setattr(runlog.time, "perf_counter", lambda: next(clock))
    bar.t0 = bar.last_line = 0.0
    for _ in range(4):
        bar.update(3_000, records(), np.full(3, 0.5), 900.0)
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue()
    assert lines == [
        "jaxlander: train 9.00k/30.0k env steps (30%), 11 s | 900 env steps/s | 2/3 training | a0: ep 0 ε 0.50 | "
        "a1: ep 0 ε 0.50 | a2: ep 0 ε 0.50",
    ]


def test_the_end_line_labels_wall_compile_and_both_rates():
    from jaxlander.runtime.runlog import end_line

    s = {"env_steps": 20_000, "wall_s": 29.3, "compile_s": 5.2, "env_steps_per_s": 922.4}
    assert end_line("runs/x", s) == (
        "run: runs/x: 20,000 env steps | wall 29.3 s, of it compiling 5.2 s | 683 env "
        "steps/s over the wall time, 922 training (without compiling and evaluation)"
    )
