"""The env worker's placement rule (system/placement.py's env_worker_rule): a pure function of the
env, the sub-envs per agent, the agents in a learner's program and its cores; the user's
--env-worker / --no-env-worker over it; and its choice, who made it and why, in summary.json's
placement."""

import json

import pytest
from support import pinned_config

from jaxlander import cli
from jaxlander.api.training import pin_choice
from jaxlander.cli.args import execution_from_args
from jaxlander.cli.parser import build_parser
from jaxlander.config import Config, Execution
from jaxlander.system import cores, placement
from jaxlander.system.placement import env_worker_choice, env_worker_rule


@pytest.mark.parametrize(
    "env_id, envs, agents, cores, on, words",
    [
        ("LunarLander-v3", 1, 1, 2, True, "1 agent x 1 sub-env (1 a vector step) on 2 cores"),  # report preset
        ("LunarLander-v3", 4, 1, 2, True, "1 agent x 4 sub-envs (4 a vector step) on 2 cores"),  # `jaxlander train`
        ("LunarLander-v3", 1, 8, 16, True, "8 agents x 1 sub-env (8 a vector step) on 16 cores"),
        ("LunarLander-v3", 4, 5, 1, False, "5 agents x 4 sub-envs on 1 core: a worker would share"),  # --seeds 0-9
        ("LunarLander-v3", 1, 1, 0, False, "on 0 core"),  # no affinity mask to read
        ("CartPole-v1", 1, 1, 2, True, "CartPole-v1 placed as LunarLander-v3, the env measured"),
    ],
)
def test_the_rule_decides_from_the_config_and_cores_alone(env_id, envs, agents, cores, on, words):
    chosen = env_worker_rule(env_id, envs, agents, cores)
    assert chosen.on is on and chosen.by == "the rule" and words in chosen.why
    assert env_worker_rule(env_id, envs, agents, cores) == chosen  # pure: the same inputs, the same choice
    assert ("placed as" in chosen.why) is (not env_id.startswith("LunarLander"))


@pytest.mark.parametrize("supported", [True, False])
def test_the_flag_overrides_the_rule_both_ways(monkeypatch, supported):
    monkeypatch.setattr(placement.envworker, "supported", lambda: supported)
    config = pinned_config(env_id="LunarLander-v3", num_envs=4)
    on = env_worker_choice(Execution(env_worker=True), config, cores_allowed=1)  # the rule would say no
    assert (on.on, on.by) == (True, "--env-worker")
    off = env_worker_choice(Execution(env_worker=False), config, cores_allowed=2)  # the rule would say yes
    assert (off.on, off.by) == (False, "--no-env-worker")
    ruled = env_worker_choice(Execution(), config, cores_allowed=2)
    assert ruled.on is supported and ruled.by == "the rule"
    if not supported:
        assert "x86-64" in ruled.why


def test_the_rule_counts_the_agents_in_the_program_at_once():
    config = pinned_config(env_id="LunarLander-v3", seeds=tuple(range(10)), max_live=2)
    assert "2 agents x 1 sub-env" in env_worker_choice(Execution(), config, cores_allowed=2).why
    assert "10 agents" in env_worker_choice(Execution(), config.replace(max_live=0), cores_allowed=2).why


@pytest.mark.parametrize(
    "execution, overlap, pin, by",
    [
        (Execution(pin_cpu="auto", async_envs=True), False, False, "--async-envs"),
        (Execution(pin_cpu="auto"), True, False, "--overlap"),
        (Execution(pin_cpu=True), False, True, "pin_cpu=True"),
        (Execution(pin_cpu="auto", env_workers=2, env_worker=False), False, None, "--env-workers 2"),
    ],
    ids=["async-envs", "overlap", "pinned-by-hand", "env-workers-k"],
)
def test_what_else_places_the_envs_is_named(execution, overlap, pin, by):
    chosen_pin, chosen = pin_choice(execution, pinned_config(overlap=overlap))
    assert chosen.by == by and chosen.on is ("--env-workers" in by)
    if pin is not None:
        assert chosen_pin == pin


@pytest.mark.parametrize("flags, want", [([], None), (["--env-worker"], True), (["--no-env-worker"], False)])
def test_the_cli_flag_reaches_the_execution(flags, want):
    for command in ("train", "tune"):
        ns = build_parser().parse_args([command, *flags])
        assert execution_from_args(ns).env_worker is want


@pytest.mark.parametrize(  # each a short training: the flag's case in the slow tier
    "flags, on, by",
    [pytest.param(["--no-env-worker"], False, "--no-env-worker", marks=pytest.mark.slow), ([], None, "the rule")],
)
def test_summary_json_records_the_choice_beside_the_learner_plan(capsys, tmp_path, flags, on, by):
    out = tmp_path / "run"
    argv = ["train", "--env-id", "CartPole-v1", "--total-steps", "200", "--learning-starts", "100", "--out", out]
    assert cli.main([str(a) for a in argv + ["--no-progress", *flags]]) == 0
    capsys.readouterr()
    summary = json.loads((out / "summary.json").read_text())
    chosen = summary["placement"]["env_worker"]
    assert chosen["by"] == by and summary["placement"]["learners"] == 1  # beside the learner plan
    assert "1 agent x 4 sub-envs" in chosen["why"] or by != "the rule"
    if on is not None:
        assert chosen["on"] is on
    if not chosen["on"]:
        assert summary["env_workers"] == 0


def test_the_default_command_keeps_its_placement():
    """`jaxlander train` (the fast preset: 1 agent x 4 sub-envs) is placed as before the rule: the
    env worker where supported, else everything on one core."""
    pin, chosen = pin_choice(Execution(pin_cpu="auto"), Config())
    if len(cores.allowed()) >= 2:
        assert pin == placement.default_pin_cpu() and chosen.by == "the rule"
    else:
        assert pin is True and not chosen.on
