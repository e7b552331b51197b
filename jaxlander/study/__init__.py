"""Studies: a config's agents as independent shards, launched locally or on Ray, retried, merged.

    summary = jaxlander.study.run(config, shards=4, out="runs/study", launcher="ray")
    summary = jaxlander.study.resume("runs/study")
    summary = jaxlander.study.train(config, out="runs/x")   # one run, its population on every core (learners.py)

The names resolve on first use (PEP 562), so the CLI's parser imports study.options (the launcher's
choices) without JAX.
"""

import importlib

_LAZY = {
    "run": "jaxlander.study.control",
    "resume": "jaxlander.study.control",
    "merge": "jaxlander.study.merged",
    "LAUNCHERS": "jaxlander.study.options",
    "Launch": "jaxlander.study.options",
    "train": "jaxlander.study.learners",
    "run_shard": "jaxlander.study.shard",
    "study_for_shard": "jaxlander.study.shard",
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    if name not in _LAZY:
        raise AttributeError(f"module 'jaxlander.study' has no attribute {name!r}")
    value = globals()[name] = getattr(importlib.import_module(_LAZY[name]), name)
    return value
