"""envs."""

from jaxlander.envs.vector import (
    EnvError,
    EnvSpec,
    EpisodeTracker,
    Replayable,
    SubEnvError,
    check_env,
    env_seeds,
    failed_sub_env,
    make_vector_env,
    restart,
    restore,
    snapshot,
    true_next_obs,
)

__all__ = ["EnvError", "EnvSpec", "EpisodeTracker", "Replayable", "SubEnvError", "check_env", "env_seeds", "failed_sub_env", "make_vector_env", "restart", "restore", "snapshot", "true_next_obs"]
