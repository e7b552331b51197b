"""config/execution.py: how a run executes, apart from what it is. Its run layout is resolved from
what is given, else the run's own execution.json, else the defaults; it is checked with the config
in one entry (config.check_run); a resume may change it."""

import json
import subprocess
import sys

import pytest
from support import pinned_config

from jaxlander.config import Config, ConfigError, Execution, check_run
from jaxlander.config.execution import DEFAULTS, RUN_FIELDS, split_legacy


def test_unset_fields_resolve_to_the_saved_run_then_the_defaults():
    assert Execution().resolved().run_fields() == DEFAULTS
    saved = dict(DEFAULTS, env_workers=2, keep_checkpoints=7)
    got = Execution(keep_checkpoints=3).resolved(saved)
    assert got.env_workers == 2 and got.keep_checkpoints == 3 and got.checkpoint_every == DEFAULTS["checkpoint_every"]
    assert Execution(keep_checkpoints=3).given() == {"keep_checkpoints": 3}


@pytest.mark.parametrize(
    "field, value, flag",
    [
        ("env_workers", -1, "--env-workers"),
        ("devices", -1, "--devices"),
        ("checkpoint_every", -5, "--checkpoint-every"),
        ("keep_checkpoints", 0, "--keep-checkpoints"),
        ("env_step_timeout", 0.0, "--env-step-timeout"),
    ],
)
def test_a_bad_run_layout_is_one_line_naming_its_flag(field, value, flag):
    with pytest.raises(ConfigError, match=flag):
        Execution(**{field: value}).resolved()


def test_one_entry_checks_the_config_the_execution_and_both_together():
    cfg = pinned_config()
    got, ex = check_run(cfg, Execution(checkpoint_every=10))
    assert got == cfg and ex.checkpoint_every == 10 and ex.keep_checkpoints == DEFAULTS["keep_checkpoints"]
    with pytest.raises(ConfigError, match="--lr"):
        check_run(cfg.replace(lr=-1.0), Execution())
    with pytest.raises(ConfigError, match="cannot be combined with --async-envs"):
        check_run(cfg, Execution(async_envs=True, env_workers=2))


def test_a_config_json_from_before_execution_still_reads():
    old = dict(pinned_config().to_dict(), checkpoint_every=400, compact=False, keep_checkpoints=9)
    config, layout = split_legacy(old)
    assert Config.from_dict(old) == pinned_config() and layout == dict(
        checkpoint_every=400, compact=False, keep_checkpoints=9
    )
    assert set(layout) <= set(RUN_FIELDS)


def test_train_saves_the_layout_and_a_resume_may_change_it(tmp_path):
    from jaxlander.api.training import resume, train
    from jaxlander.errors import AlreadyFinished

    cfg = pinned_config(total_steps=300, learning_starts=100, batch_size=16, buffer_size=500, hidden=(8,))
    train(cfg, out=tmp_path / "run", execution=Execution(checkpoint_every=100, keep_checkpoints=5))
    saved = json.loads((tmp_path / "run" / "execution.json").read_text())
    assert saved == dict(DEFAULTS, checkpoint_every=100, keep_checkpoints=5)
    assert len(list((tmp_path / "run" / "checkpoints").iterdir())) == 3  # 100, 200 and 300 steps
    with pytest.raises(AlreadyFinished):
        resume(tmp_path / "run", execution=Execution(keep_checkpoints=1))


def test_the_cli_prints_the_run_layout_it_was_given_and_reads_it_back(tmp_path):
    from jaxlander.cli import args as cli_args
    from jaxlander.cli import parser

    args = ["train", "--env-id", "CartPole-v1", "--checkpoint-every", "0", "--no-compact"]
    out = subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", *args, "--print-config"], capture_output=True, text=True, check=True
    ).stdout
    assert out.startswith("compact = false\ncheckpoint_every = 0\n")
    (tmp_path / "c.toml").write_text(out)
    ns = parser.build_parser().parse_args(["train", "--config", str(tmp_path / "c.toml")])
    assert cli_args.execution_from_args(ns).given() == {"compact": False, "checkpoint_every": 0}
    assert cli_args.config_from_args(ns).env_id == "CartPole-v1"
