"""The rules one config must pass to be trained, each a one-line ConfigError naming its flag.

`config.validate` applies them to a config, or to each member of a grid; they live here so that
experiment.py holds the fields, presets and grids, and this the checks that grow with every flag.
They read a config's fields by name and import nothing of it (experiment.py imports them).
"""

from __future__ import annotations

import json
import math

from jaxlander.config import families
from jaxlander.config.choices import (
    ALGOS,
    EPS_DECAY_UNITS,
    EPS_SCHEDULES,
    LOSSES,
    PARAMS,
    PRECISIONS,
    PRESET_NAMES,
    SOLVED_BY,
    TARGET_UPDATES,
)
from jaxlander.errors import ConfigError


def check(ok: bool, msg: str) -> None:
    """Raise ConfigError(msg) unless `ok`."""
    if not ok:
        raise ConfigError(msg)


def check_one(c):
    """Return Config `c` if one agent of it can be trained; raise ConfigError naming the flag otherwise."""
    _check_env_recipe(c)
    check(c.algo in ALGOS, f"--algo must be one of {', '.join(ALGOS)}, got {c.algo!r}")
    families.check(c)  # its family's own hyperparameters, and the flags it refuses
    check(
        c.target_update in TARGET_UPDATES,
        f"--target-update must be one of {', '.join(TARGET_UPDATES)}, got {c.target_update!r}",
    )
    check(
        not (ALGOS[c.algo] and c.target_update == "none"),
        f"--algo {c.algo} needs a target network: use --target-update hard or soft",
    )
    check(c.loss in LOSSES, f"--loss must be one of {', '.join(LOSSES)}, got {c.loss!r}")
    check(c.lr > 0, f"--lr must be > 0, got {c.lr}")
    check(0.0 <= c.gamma <= 1.0, f"--gamma must be in [0, 1], got {c.gamma}")
    check(c.target_period >= 1, f"--target-period must be >= 1, got {c.target_period}")
    check(0.0 < c.tau <= 1.0, f"--tau must be in (0, 1], got {c.tau}")
    check(c.batch_size >= 1, f"--batch-size must be >= 1, got {c.batch_size}")
    check(c.buffer_size >= 1, f"--buffer-size must be >= 1, got {c.buffer_size}")
    check(
        c.batch_size <= c.buffer_size,
        f"--batch-size ({c.batch_size}) cannot exceed --buffer-size ({c.buffer_size})",
    )
    check(
        c.num_envs <= c.buffer_size,
        f"--num-envs ({c.num_envs}) cannot exceed --buffer-size ({c.buffer_size})",
    )
    check(c.precision in PRECISIONS, f"--precision must be one of {', '.join(PRECISIONS)}, got {c.precision!r}")
    check(len(c.hidden) >= 1 and all(h >= 1 for h in c.hidden), f"--hidden needs positive widths, got {c.hidden}")
    check(
        c.max_grad_norm is None or c.max_grad_norm > 0,
        f"--max-grad-norm must be > 0, got {c.max_grad_norm}",
    )
    check(c.n_step >= 1, f"--n-step must be >= 1, got {c.n_step}")
    check(c.per_alpha >= 0, f"--per-alpha must be >= 0, got {c.per_alpha}")
    check(0.0 <= c.per_beta <= 1.0, f"--per-beta must be in [0, 1], got {c.per_beta}")
    check(c.per_beta_steps >= 1, f"--per-beta-steps must be >= 1, got {c.per_beta_steps}")
    check(c.per_eps > 0, f"--per-eps must be > 0, got {c.per_eps}")
    return _validate_run(c)


def _validate_run(c):
    """The exploration, schedule and run-length half of `check_one`."""
    check(c.eps_schedule in EPS_SCHEDULES, f"--eps-schedule must be one of {', '.join(EPS_SCHEDULES)}")
    check(c.eps_decay_unit in EPS_DECAY_UNITS, f"--eps-decay-unit must be one of {', '.join(EPS_DECAY_UNITS)}")
    check(0.0 <= c.eps_min <= 1.0, f"--eps-min must be in [0, 1], got {c.eps_min}")
    check(0.0 <= c.eps_start <= 1.0, f"--eps-start must be in [0, 1], got {c.eps_start}")
    check(c.eps_min <= c.eps_start, f"--eps-min ({c.eps_min}) cannot exceed --eps-start ({c.eps_start})")
    check(0.0 < c.eps_decay <= 1.0, f"--eps-decay must be in (0, 1], got {c.eps_decay}")
    check(c.eps_decay_steps >= 1, f"--eps-decay-steps must be >= 1, got {c.eps_decay_steps}")
    check(c.learning_starts >= 0, f"--learning-starts must be >= 0, got {c.learning_starts}")
    check(
        c.learning_starts <= c.buffer_size,
        f"--learning-starts ({c.learning_starts}) cannot exceed --buffer-size ({c.buffer_size})",
    )
    check(c.updates_per_step >= 1, f"--updates-per-step must be >= 1, got {c.updates_per_step}")
    check(c.num_envs >= 1, f"--num-envs must be >= 1, got {c.num_envs}")
    check(len(c.seeds) >= 1, "--seeds needs at least one seed")
    check(len(set(c.seeds)) == len(c.seeds), f"--seeds must be distinct, got {list(c.seeds)}")
    check(all(s >= 0 for s in c.seeds), f"--seeds must be >= 0, got {list(c.seeds)}")
    check(c.total_steps >= 1, f"--total-steps must be >= 1, got {c.total_steps}")
    check(c.max_episodes is None or c.max_episodes >= 1, f"--max-episodes must be >= 1, got {c.max_episodes}")
    check(c.eval_episodes >= 0, f"--eval-episodes must be >= 0, got {c.eval_episodes}")
    check(c.eval_every >= 0, f"--eval-every must be >= 0 (0: no evaluation during training), got {c.eval_every}")
    check(c.eval_starts >= 0, f"--eval-starts must be >= 0, got {c.eval_starts}")
    check(c.eval_during_episodes >= 1, f"--eval-during-episodes must be >= 1, got {c.eval_during_episodes}")
    check(c.solved_by in SOLVED_BY, f"--solved-by must be one of {', '.join(SOLVED_BY)}, got {c.solved_by!r}")
    check(
        c.solved_by == "train" or c.eval_every > 0,
        "--solved-by eval needs --eval-every N (N > 0); add --solved-by train to train without evaluations",
    )
    check(math.isfinite(c.eval_lcb_z) and c.eval_lcb_z >= 0, f"--eval-lcb-z must be a number >= 0, got {c.eval_lcb_z}")
    check(
        c.eval_lcb_z == 0 or c.eval_during_episodes >= 2,
        "--eval-lcb-z needs --eval-during-episodes >= 2 (a standard error needs two episodes)",
    )
    check(c.params in PARAMS, f"--params must be one of {', '.join(PARAMS)}, got {c.params!r}")
    check(c.log_every >= 1, f"--log-every must be >= 1, got {c.log_every}")
    check(c.max_live >= 0, f"--max-live must be >= 0 (0: all agents at once), got {c.max_live}")
    check(c.preset in PRESET_NAMES, f"--preset must be one of {', '.join(PRESET_NAMES)}")
    return c


def _check_env_recipe(c) -> None:
    """--env-id, --env-import, --env-kwargs and --env-fn, before any module is imported."""
    check(
        isinstance(c.env_id, str) and c.env_id.strip() != "", f"--env-id must be a non-empty string, got {c.env_id!r}"
    )
    try:
        kwargs = json.loads(c.env_kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"--env-kwargs must be a JSON object, e.g. '{{\"gravity\": -5.0}}': {exc}") from None
    check(isinstance(kwargs, dict), f"--env-kwargs must be a JSON object (a table in a file), got {c.env_kwargs}")
    for name in c.env_imports:
        check(
            isinstance(name, str) and all(p.isidentifier() for p in name.split(".")),
            f"--env-import takes a module name such as mypackage.envs, got {name!r}",
        )
    if c.env_fn is not None:
        module, sep, fn = c.env_fn.partition(":")
        check(bool(sep and module and fn), f"--env-fn must be MODULE:FUNCTION, got {c.env_fn!r}")
