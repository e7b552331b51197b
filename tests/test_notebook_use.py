"""Library use from a notebook: a cell run again with train(..., exist_ok=True) reads the
finished run back, continues an unfinished one and never removes one of another config; the lazy
exports show in dir() and help()."""

import json
import pydoc

import numpy as np
import pytest
from support import pinned_config

import jaxlander
from jaxlander.config import ConfigError


def tiny(**changes):
    return pinned_config(total_steps=300, hidden=(8,), learning_starts=64, buffer_size=1_000, **changes)


@pytest.mark.slow  # trains a run: the full tier
def test_exist_ok_reads_a_finished_run_back_and_never_removes_another(tmp_path):
    run = tmp_path / "run"
    first = jaxlander.train(tiny(), out=run)
    with pytest.raises(ConfigError, match=r"out=.* already holds files; train\(\.\.\., exist_ok=True\)"):
        jaxlander.train(tiny(), out=run)
    episodes = (run / "episodes.csv").read_text()
    again = jaxlander.train(tiny(), out=run, exist_ok=True)  # the cell run again
    assert again.summary == first.summary and (run / "episodes.csv").read_text() == episodes
    assert [a.returns for a in again.agents] == [a.returns for a in first.agents]
    np.testing.assert_array_equal(np.asarray(again.state.params), np.asarray(first.state.params))
    with pytest.raises(ConfigError, match=r"holds a run of another config \(lr differ\); it is left as it is"):
        jaxlander.train(tiny(lr=5e-4), out=run, exist_ok=True)
    assert (run / "episodes.csv").read_text() == episodes
    other = tmp_path / "notes"
    other.mkdir()
    (other / "mine.txt").write_text("keep")
    with pytest.raises(ConfigError, match="no jaxlander run"):
        jaxlander.train(tiny(), out=other, exist_ok=True)
    assert (other / "mine.txt").read_text() == "keep"


@pytest.mark.slow  # trains a run: the full tier
def test_exist_ok_continues_an_unfinished_run(tmp_path):
    run = tmp_path / "run"
    done = jaxlander.train(tiny(), out=run)
    (run / "summary.json").unlink()  # as if it had stopped after its last checkpoint
    again = jaxlander.train(tiny(), out=run, exist_ok=True)
    assert json.loads((run / "summary.json").read_text())["agents"] == done.summary["agents"]
    assert again.agents[0].env_steps == 300


def test_the_lazy_exports_show_in_dir_and_help():
    names = dir(jaxlander)
    for name in ("train", "resume", "load_policy", "Config", "preset", "Callback", "Execution"):
        assert name in names, name
    text = pydoc.render_doc(jaxlander, renderer=pydoc.plaintext)
    assert "train(config" in text and "class Config" in text and "load_policy(run_dir" in text
