"""The Rainbow family's declaration (Hessel et al. 2018): `--algo rainbow` is C51 with double
selection, prioritized replay (priorities from the per-sample cross-entropy), a dueling head over
atoms, 3-step returns and noisy nets. Those are its preset's additions (`--preset fast|report`,
which the CLI always starts from, and `jaxlander.preset(name, "rainbow")`); each can be turned
off again for an ablation. It declares C51's hyperparameters again (the same Hyper objects).
"""

from __future__ import annotations

from jaxlander.config.families import Declaration
from jaxlander.config.families import c51

RAINBOW = {"double": True, "prioritized": True, "dueling": True, "n_step": 3, "noisy": True}


def _preset(name: str, algo: str) -> dict:
    return dict(RAINBOW)


DECLARATION = Declaration(
    name="rainbow",
    algos={"rainbow": True},
    implementation="jaxlander.algorithms.rainbow",
    param_count=c51.DECLARATION.param_count,
    hypers=c51.DECLARATION.hypers,
    refuse=c51.DECLARATION.refuse,
    network=c51.describe,
    refuse_flag=c51.DECLARATION.refuse_flag,
    preset=_preset,
    summary="Rainbow: C51 + double selection + prioritized replay + dueling + 3-step returns + noisy nets "
    "(--preset fast|report adds these to the preset's learner)",
)
