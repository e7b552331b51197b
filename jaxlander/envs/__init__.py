"""Host-side environments, no JAX: Gymnasium vector envs with SAME_STEP autoreset and replayable
snapshots (vector.py), the env worker process (envworker.py) and several of them as one vector env
(workerpool.py). The package re-exports vector.py's names."""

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

__all__ = [
    "EnvError",
    "EnvSpec",
    "EpisodeTracker",
    "Replayable",
    "SubEnvError",
    "check_env",
    "env_seeds",
    "failed_sub_env",
    "make_vector_env",
    "restart",
    "restore",
    "snapshot",
    "true_next_obs",
]
