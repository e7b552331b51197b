"""runtime/heartbeat.py and system/compiles.py: what a run's heartbeat says and when it is
written, without processes; that an XLA compile announces itself (a jax upgrade that moves its
compile event fails here); and a small run's beats, phase by phase."""

import json

import jax
import numpy as np
import pytest

import jaxlander
from jaxlander.runtime import heartbeat
from jaxlander.runtime.heartbeat import Heartbeat
from jaxlander.system import compiles


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def written(run_dir) -> dict:
    return json.loads((run_dir / heartbeat.FILE).read_text())


def test_a_heartbeat_starts_and_beats_at_most_once_a_period(tmp_path):
    clock = FakeClock()
    beat = Heartbeat(tmp_path, every=1.0, clock=clock)
    first = written(tmp_path)
    assert first["phase"] == "starting" and first["seq"] == 1 and first["env_steps"] == 0
    assert {"pid", "host", "time", "what"} <= first.keys()
    beat.set("training")
    assert written(tmp_path)["seq"] == 2  # a change of phase is written at once
    for steps in range(1, 50):  # within the period: counted, not written
        clock.now += 0.01
        beat.beat(steps)
    assert written(tmp_path)["seq"] == 2
    clock.now += 1.0
    beat.beat(50)
    assert written(tmp_path) | {"time": 0} == {**first, "seq": 3, "phase": "training", "env_steps": 50, "time": 0}
    assert [p.name for p in tmp_path.iterdir()] == [heartbeat.FILE]  # replaced whole: no temporary left


def test_phases_nest_and_a_compile_is_announced_then_ended(tmp_path):
    beat = Heartbeat(tmp_path)
    beat.set("training")
    with beat.during("evaluating"):
        assert written(tmp_path)["phase"] == "evaluating"
        beat.compiling("jit(act)")
        assert (written(tmp_path)["phase"], written(tmp_path)["what"]) == ("compiling", "jit(act)")
        beat.compiled()
        assert (written(tmp_path)["phase"], written(tmp_path)["what"]) == ("evaluating", None)
    assert written(tmp_path)["phase"] == "training"
    beat.compiled()  # an end without its start changes nothing
    assert beat.phase == "training"


def test_no_run_directory_or_one_not_made_yet_writes_nothing(tmp_path):
    Heartbeat(None).beat(5)
    beat = Heartbeat(tmp_path / "not-yet")
    beat.set("training")
    assert not (tmp_path / "not-yet").exists()


def test_read_gives_none_for_a_missing_or_garbled_heartbeat(tmp_path):
    assert heartbeat.read(tmp_path) is None
    (tmp_path / heartbeat.FILE).write_text("{half")
    assert heartbeat.read(tmp_path) is None
    (tmp_path / heartbeat.FILE).write_text('{"pid": 1}')
    assert heartbeat.read(tmp_path) is None
    Heartbeat(tmp_path)
    assert heartbeat.read(tmp_path)["phase"] == "starting"


def test_an_xla_compile_announces_itself_and_its_end():
    events = []
    with compiles.announced(lambda what: events.append(("start", what)), lambda: events.append(("end",))):
        jax.jit(lambda x: x * 3.0 + 1.25)(np.arange(7.0)).block_until_ready()  # a new program: it compiles
    starts = [e[1] for e in events if e[0] == "start"]
    assert starts == ["tracing <lambda>", "lowering jit(<lambda>)", "jit(<lambda>)"], events
    assert events[1::2] == [("end",)] * 3, events  # each stage ends before the next starts
    before = len(events)
    jax.jit(lambda x: x * 5.0 - 2.5)(np.arange(7.0)).block_until_ready()
    assert len(events) == before  # outside the block: nothing is called


@pytest.mark.slow
def test_a_run_beats_through_its_phases_and_ends_at_its_last_step(tmp_path, monkeypatch):
    seen = []
    write = Heartbeat.write

    def recording(self):
        write(self)
        if self.path is not None:
            seen.append((self.phase, self.what))

    monkeypatch.setattr(Heartbeat, "write", recording)
    config = jaxlander.preset("report").replace(
        env_id="CartPole-v1",
        total_steps=300,
        learning_starts=50,
        buffer_size=1000,
        batch_size=16,
        hidden=(8, 8),
        eval_episodes=2,
        eval_every=150,
        eval_during_episodes=1,
        seeds=(0, 1),
    )
    jaxlander.train(config, out=tmp_path / "run", execution=jaxlander.Execution(checkpoint_every=150))
    phases = [p for p, _ in seen]
    assert phases[0] == "starting" and {"compiling", "training", "evaluating", "checkpointing"} <= set(phases)
    assert ("compiling", "jit(_step)") in seen
    last = written(tmp_path / "run")
    assert last["env_steps"] == 300 and last["phase"] == "training"  # the base phase, after the final evaluation
