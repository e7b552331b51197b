"""The registry's declarations (config/families) reach the CLI: each family's own hyperparameters
are flags of `train --help`, parsed into the Config, and nothing else of the registry (the Config's
`algo_options` store) is a flag. JAX-free: nothing here builds an algorithm."""

import pytest

from jaxlander.cli import args as cli_args
from jaxlander.cli.parser import build_parser
from jaxlander.config import families


@pytest.fixture
def toy(monkeypatch):
    """A family `toy` (--algo toy_dqn) with one static hyperparameter, declared for one test."""
    for name in ("DECLARED", "FAMILY_OF", "HYPERS"):
        monkeypatch.setattr(families, name, dict(getattr(families, name)))
    return families.declare(
        families.Declaration(
            name="toy",
            algos={"toy_dqn": True},
            implementation="jaxlander.no_such_module",  # never imported: nothing is built
            param_count=lambda config, obs_dim, num_actions: 0,
            hypers=(
                families.Hyper(
                    "toy_atoms",
                    51,
                    "atoms of the support",
                    kind="static",
                    type=int,
                    check=lambda v: None if v > 1 else "must be > 1",
                ),
            ),
            summary="a family declared by a test",
        )
    )


def train_args(*flags):
    return build_parser().parse_args(["train", "--no-progress", *flags])


def test_the_registry_store_is_not_a_flag():
    assert "--algo-options" not in build_parser()._subparsers._group_actions[0].choices["train"].format_help()


def test_a_familys_hyperparameter_is_a_flag_that_reaches_the_config(toy):
    help_text = build_parser()._subparsers._group_actions[0].choices["train"].format_help()
    assert "experiment: toy (--algo toy_dqn)" in help_text and "--toy-atoms" in help_text
    config = cli_args.config_from_args(train_args("--algo", "toy_dqn", "--toy-atoms", "21"))
    assert config.algo == "toy_dqn" and config.toy_atoms == 21
    assert cli_args.config_from_args(train_args("--algo", "toy_dqn")).toy_atoms == 51  # its default


def test_a_familys_hyperparameter_is_checked_in_one_line(toy):
    with pytest.raises(families.ConfigError, match="^--toy-atoms must be > 1$"):
        cli_args.config_from_args(train_args("--algo", "toy_dqn", "--toy-atoms", "1"))
    with pytest.raises(families.ConfigError, match="--toy-atoms is a hyperparameter of toy, not of --algo double_dqn"):
        cli_args.config_from_args(train_args("--algo", "double_dqn", "--toy-atoms", "21"))
