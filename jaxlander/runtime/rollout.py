"""Deprecated name of runtime/episodes.py (episodes played by fixed params: evaluation, video).
Importing it warns; it re-exports the same functions."""

import warnings

from jaxlander.runtime.episodes import evaluate, evaluate_policies, make_eval_act, record_video, summarize  # noqa: F401

warnings.warn(
    "jaxlander.runtime.rollout is deprecated; use jaxlander.runtime.episodes", DeprecationWarning, stacklevel=2
)
