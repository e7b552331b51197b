"""Experiment files: TOML, YAML, JSON and a run's config.json; flags > file > preset; grids; one-line errors."""

import json

import pytest

from jaxlander import cli
from jaxlander.cli import args as cli_args
from jaxlander.cli import parser
from jaxlander.config import ConfigError, preset
from jaxlander.config.files import read_config_file, to_toml


def resolved(*argv):
    return cli_args.config_from_args(parser.build_parser().parse_args(["train", *argv]))


@pytest.mark.parametrize(
    "name,text",
    [
        ("c.toml", 'env-id = "CartPole-v1"\nlr = 0.01\nhidden = [16]\nmax_grad_norm = "none"\n'),
        ("c.yaml", "env_id: CartPole-v1\nlr: 0.01\nhidden: [16]\nmax_grad_norm: null\n"),
        ("c.json", '{"env_id": "CartPole-v1", "lr": 0.01, "hidden": [16], "max_grad_norm": null}'),
    ],
)
def test_each_format_overrides_the_preset_and_flags_override_it(tmp_path, name, text):
    (tmp_path / name).write_text(text)
    c = resolved("--config", str(tmp_path / name), "--lr", "0.02")
    assert (c.env_id, c.lr, c.hidden, c.max_grad_norm) == ("CartPole-v1", 0.02, (16,), None)
    assert c.gamma == preset("fast").gamma


def test_lists_make_a_grid(tmp_path):
    (tmp_path / "g.toml").write_text('lr = [0.001, 0.0005]\nalgo = ["dqn", "double_dqn"]\nseeds = [0, 1]\n')
    c = resolved("--config", str(tmp_path / "g.toml"))
    assert len(c.variants) == 4 and c.seeds == (0, 1)
    assert c == resolved("--lr", "0.001", "0.0005", "--algo", "dqn", "double_dqn", "--seeds", "0", "1")


def test_print_config_round_trips_and_a_runs_config_json_works(tmp_path, capsys):
    assert cli.main(["train", "--print-config", "--lr", "0.001", "0.002", "--gamma", "0.9"]) == 0
    (tmp_path / "p.toml").write_text(capsys.readouterr().out)
    want = resolved("--lr", "0.001", "0.002", "--gamma", "0.9")
    assert resolved("--config", str(tmp_path / "p.toml")) == want
    (tmp_path / "config.json").write_text(json.dumps(want.to_dict()))
    assert resolved("--config", str(tmp_path / "config.json")) == want


@pytest.mark.parametrize(
    "text,words",
    [
        ("lrr = 0.1\n", "unknown key 'lrr'; did you mean 'lr'?"),
        ('lr = "fast"\n', "lr must be a number"),
        ("hidden = [1.5]\n", "hidden must be a list of integers"),
        ("lr = \n", "cannot read it"),
    ],
)
def test_bad_files_are_one_line_exit_2(tmp_path, capsys, text, words):
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(ConfigError, match=words.replace("?", r"\?")):
        read_config_file(tmp_path / "bad.toml")
    assert cli.main(["train", "--config", str(tmp_path / "bad.toml"), "--print-config"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_to_toml_writes_every_field():
    text = to_toml(preset("report", "dqn"))
    assert 'algo = "dqn"' in text and 'max_episodes = "none"' in text and "variants" not in text


# ---- a newcomer's files --------------------------------------------------------------------------


def test_yaml_reads_1e_3_as_a_number(tmp_path):
    (tmp_path / "c.yaml").write_text("lr: 1e-3\ngamma: 9.8E-1\ntau: +5e-3\nenv_id: 1e3x\n")
    fields = read_config_file(tmp_path / "c.yaml")
    assert (fields["lr"], fields["gamma"], fields["tau"], fields["env_id"]) == (1e-3, 0.98, 5e-3, "1e3x")


@pytest.mark.parametrize(
    "text,words",
    [
        (
            "learning_rate = 1e-3\n",
            "unknown key 'learning_rate'; jaxlander calls it 'lr' (Stable-Baselines3's learning_rate)",
        ),
        ("exploration_final_eps = 0.05\n", "jaxlander calls it 'eps_min'"),
        (
            "target_update_interval = 1000\n",
            "jaxlander calls it 'target_period' (Stable-Baselines3's "
            "target_update_interval): counted in gradient steps, not env steps",
        ),
        ("train_freq = 4\n", "jaxlander calls it 'updates_per_step'"),
        ("gradient_steps = 1\n", "gradient steps per vector step"),
        (
            "batch_size = [32, 64]\n",
            "batch_size cannot be a grid (a list of values); the fields a grid may vary are "
            "algo, target_update, target_period, tau, lr,",
        ),
    ],
)
def test_sb3_names_and_grids_are_answered_in_one_line(tmp_path, capsys, text, words):
    (tmp_path / "sb3.toml").write_text(text)
    with pytest.raises(ConfigError, match=re_escape(words)):
        read_config_file(tmp_path / "sb3.toml")
    assert cli.main(["train", "--config", str(tmp_path / "sb3.toml"), "--print-config"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def re_escape(text):
    import re

    return re.escape(text)


def test_a_value_the_file_gave_is_reported_by_file_and_key(tmp_path, capsys):
    path = tmp_path / "neg.toml"
    path.write_text("lr = -0.001\n")
    assert cli.main(["train", "--config", str(path), "--print-config"]) == 2
    assert capsys.readouterr().err == f"jaxlander: error: --config {path}: lr must be > 0, got -0.001\n"
    assert cli.main(["train", "--config", str(path), "--lr", "-1", "--print-config"]) == 2  # the flag's own
    assert capsys.readouterr().err == "jaxlander: error: --lr must be > 0, got -1.0\n"


def test_env_import_is_a_key_as_the_flag_is_named(tmp_path):
    (tmp_path / "e.toml").write_text('env-import = "signenv"\n')
    assert read_config_file(tmp_path / "e.toml") == {"env_imports": ("signenv",)}
