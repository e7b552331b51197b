"""Config validation, presets and serialisation."""

import dataclasses

import pytest
from support import pinned_config

from jaxlander.config import FAST_EVALUATION, Config, ConfigError, Execution, field_docs, preset, validate
from jaxlander.config.execution import DEFAULTS, RUN_FIELDS

BAD = [
    pytest.param(dict(lr=0.0), "--lr", id="lr-zero"),
    pytest.param(dict(lr=-1e-3), "--lr", id="lr-negative"),
    pytest.param(dict(gamma=1.5), "--gamma", id="gamma-above-1"),
    pytest.param(dict(gamma=-0.1), "--gamma", id="gamma-below-0"),
    pytest.param(dict(batch_size=128, buffer_size=64), "cannot exceed --buffer-size", id="batch-over-buffer"),
    pytest.param(dict(target_period=0), "--target-period", id="target-period-0"),
    pytest.param(dict(tau=0.0), "--tau", id="tau-0"),
    pytest.param(dict(tau=1.5), "--tau", id="tau-above-1"),
    pytest.param(dict(algo="double_dqn", target_update="none"), "needs a target network", id="ddqn-no-target"),
    pytest.param(dict(num_envs=0), "--num-envs", id="num-envs-0"),
    pytest.param(dict(num_envs=10, buffer_size=8, batch_size=4), "--num-envs", id="num-envs-over-buffer"),
    pytest.param(dict(hidden=()), "--hidden", id="no-hidden"),
    pytest.param(dict(hidden=(8, 0)), "--hidden", id="zero-width"),
    pytest.param(dict(seeds=()), "--seeds", id="no-seeds"),
    pytest.param(dict(seeds=(1, 1)), "distinct", id="repeated-seeds"),
    pytest.param(dict(seeds=(-1,)), "--seeds", id="negative-seed"),
    pytest.param(dict(eps_min=0.5, eps_start=0.2), "--eps-min", id="eps-min-over-start"),
    pytest.param(dict(eps_decay=0.0), "--eps-decay", id="eps-decay-0"),
    pytest.param(dict(max_grad_norm=0.0), "--max-grad-norm", id="grad-norm-0"),
    pytest.param(dict(total_steps=0), "--total-steps", id="total-steps-0"),
    pytest.param(dict(eval_episodes=-1), "--eval-episodes", id="eval-negative"),
    pytest.param(dict(max_live=-1), "--max-live", id="max-live-negative"),
    pytest.param(dict(loss="l1"), "--loss", id="unknown-loss"),
    pytest.param(dict(precision="float16"), "--precision", id="unknown-precision"),
    pytest.param(dict(algo="sarsa"), "--algo", id="unknown-algo"),
    pytest.param(dict(n_step=0), "--n-step must be >= 1", id="n-step-0"),
    pytest.param(dict(prioritized=True, per_alpha=-1.0), "--per-alpha must be >= 0", id="per-alpha-negative"),
    pytest.param(dict(per_beta=1.5), "--per-beta must be in [0, 1]", id="per-beta-above-1"),
    pytest.param(dict(per_beta=-0.1), "--per-beta must be in [0, 1]", id="per-beta-negative"),
    pytest.param(dict(per_beta_steps=0), "--per-beta-steps must be >= 1", id="per-beta-steps-0"),
    pytest.param(dict(per_eps=0.0), "--per-eps must be > 0", id="per-eps-0"),
]


@pytest.mark.parametrize("changes, fragment", BAD)
def test_validation_errors(changes, fragment):
    with pytest.raises(ConfigError) as info:
        validate(pinned_config(**changes))
    msg = str(info.value)
    assert fragment in msg
    assert "\n" not in msg


# The run-layout fields are an Execution's (config/execution.py), checked when it is resolved.
EXECUTION_BAD = [
    pytest.param(dict(env_workers=-1), "--env-workers", id="env-workers-negative"),
    pytest.param(dict(devices=-1), "--devices", id="devices-negative"),
    pytest.param(dict(checkpoint_every=-1), "--checkpoint-every", id="checkpoint-every-negative"),
    pytest.param(dict(env_step_timeout=0.0), "--env-step-timeout", id="env-step-timeout-0"),
    pytest.param(dict(keep_checkpoints=0), "--keep-checkpoints", id="keep-checkpoints-0"),
]


@pytest.mark.parametrize("changes, fragment", EXECUTION_BAD)
def test_execution_validation_errors(changes, fragment):
    with pytest.raises(ConfigError) as info:
        Execution(**changes).resolved()
    msg = str(info.value)
    assert fragment in msg
    assert "\n" not in msg


def test_execution_resolves_chosen_then_saved_then_defaults():
    assert Execution().resolved().run_fields() == DEFAULTS
    saved = dict(DEFAULTS, env_workers=1, checkpoint_every=300)
    got = Execution(env_workers=2).resolved(saved).run_fields()
    assert got == dict(DEFAULTS, env_workers=2, checkpoint_every=300)


def test_run_layout_fields_are_no_config_fields():
    """They moved to Execution: Config refuses them, and an old config.json holding them still loads."""
    for name in RUN_FIELDS:
        with pytest.raises(TypeError):
            pinned_config().replace(**{name: DEFAULTS[name]})
    c = pinned_config()
    assert Config.from_dict(dict(c.to_dict(), **DEFAULTS)) == c


@pytest.mark.parametrize(
    "changes",
    [
        {},
        dict(gamma=0.0),
        dict(gamma=1.0),
        dict(tau=1.0),
        dict(target_period=1),
        dict(batch_size=64, buffer_size=64, learning_starts=64),
        dict(algo="dqn", target_update="none"),
        dict(algo="dqn", target_update="hard"),
        dict(max_grad_norm=10.0),
        dict(max_episodes=3),
        dict(prioritized=True, per_alpha=0.0, per_beta=1.0, per_beta_steps=1),
        dict(n_step=5),
        dict(dueling=True),
    ],
)
def test_valid_configs_pass(changes):
    c = pinned_config(**changes)
    assert validate(c) is c


def test_defaults_and_presets_are_valid():
    for c in (Config(), preset("fast"), preset("fast", "dqn"), preset("report"), preset("report", "dqn")):
        assert validate(c) is c


def test_config_error_is_value_error():
    assert issubclass(ConfigError, ValueError)


def test_report_preset():
    dqn = preset("report", "dqn")
    assert (dqn.algo, dqn.target_update, dqn.loss, dqn.buffer_size) == ("dqn", "none", "mse", 1_000_000)
    assert (dqn.lr, dqn.gamma, dqn.batch_size, dqn.hidden) == (1e-3, 0.99, 64, (128, 128))
    assert (dqn.eps_schedule, dqn.eps_decay, dqn.eps_min, dqn.eps_decay_unit) == ("exp", 0.996, 0.01, "update")
    assert dqn.preset == "report"
    ddqn = preset("report", "double_dqn")
    assert (ddqn.target_update, ddqn.target_period) == ("hard", 100)
    validate(dqn)
    validate(ddqn)


def test_fast_preset_and_unknown_presets():
    assert preset("fast") == Config(preset="fast", **FAST_EVALUATION)
    assert (preset("fast").solved_by, Config().solved_by, Config().eval_every) == ("eval", "train", 0)
    assert preset("fast", "dqn").algo == "dqn"
    validate(preset("fast"))
    with pytest.raises(ConfigError, match="unknown preset"):
        preset("slow")
    with pytest.raises(ConfigError, match="unknown algo"):
        preset("fast", "sarsa")


def test_fast_preset_is_the_report_learner_on_four_envs():
    # The tuned preset measured in BENCHMARKS.md: the report's learner with a target net for DQN
    # too, on 4 envs with 4 gradient steps per vector step (the report's replay ratio of 1), that
    # stops by a greedy evaluation's lower bound.
    for algo in ("dqn", "double_dqn"):
        expected = preset("report", algo).replace(
            target_update="hard",
            num_envs=4,
            updates_per_step=4,
            preset="fast",
            eval_every=10_000,
            eval_starts=50_000,
            eval_during_episodes=30,
            solved_by="eval",
            eval_lcb_z=2.0,
        )
        assert preset("fast", algo) == expected


def test_dict_round_trip():
    c = pinned_config(hidden=(32, 16), seeds=(4, 2), max_grad_norm=5.0)
    d = c.to_dict()
    assert d["hidden"] == (32, 16)
    # JSON turns tuples into lists; from_dict restores them.
    d = dict(d, hidden=[32, 16], seeds=[4, 2])
    assert Config.from_dict(d) == c
    with pytest.raises(ConfigError, match="unknown config keys: bogus"):
        Config.from_dict(dict(d, bogus=1))


def test_replace_is_frozen_copy():
    c = pinned_config(lr=1e-3)
    d = c.replace(lr=0.5)
    assert d.lr == 0.5 and c.lr == 1e-3 and d.gamma == c.gamma
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.lr = 0.1  # type: ignore[misc]


def test_every_field_has_help_text():
    docs = field_docs()
    assert set(docs) == {f.name for f in dataclasses.fields(Config)}
    assert all(docs.values())
    assert docs["tau"] == "Polyak rate of soft target updates, in (0, 1]."


def test_learning_starts_beyond_buffer_is_rejected():
    """The buffer never holds more than buffer_size rows, and learning waits for learning_starts
    rows, so learning_starts > buffer_size trains nothing: 0 gradient steps, silently.
    (config/rules.py refuses it, naming the flag.)"""
    with pytest.raises(ConfigError, match="--learning-starts"):
        validate(pinned_config(buffer_size=100, batch_size=32, learning_starts=1000))


def test_prioritized_exponents_vary_in_a_grid_only_with_prioritized_replay():
    from jaxlander.config import describe, grid, relevant, variant_configs

    base = lambda algo: pinned_config(algo=algo)
    c = grid(base, {"prioritized": True}, {"per_alpha": [0.4, 0.6], "per_beta": [0.4, 1.0]})
    assert sorted((v.per_alpha, v.per_beta) for v in variant_configs(c)) == [
        (0.4, 0.4),
        (0.4, 1.0),
        (0.6, 0.4),
        (0.6, 1.0),
    ]
    assert "per_alpha=0.4" in describe(variant_configs(c)[0])
    assert not relevant(pinned_config(), "per_alpha")
    with pytest.raises(ConfigError, match="--per-alpha is given several values but has no effect"):
        grid(base, {}, {"per_alpha": [0.4, 0.6]})
