"""How many learner programs a run's population trains in, and how many run at once: the rule of
"Every core learns" (docs/guide/scaling.md; the measurements in BENCHMARKS.md, "Scaling").

Past a few agents a wider program gains little on its core, while a second core nearly doubles the
rate, so a population wider than one chunk is cut into chunks, each a learner process (a local
shard, study/local.py). From the agents A, the sub-envs per agent N and the allowed cores C:
    width W    = max(1, min(CHUNK_AGENTS, CHUNK_ROWS // N))   agents per learner program
    learners K = ceil(A / W)                                   chunks of sizes within one of each other
    at once    = min(K, C), each on max(1, C // K) cores (its loop, and env workers if it has 2+)
K never depends on C (an agent's floats depend on its program's width), so the same command gives
the same episodes.csv on 1, 2 or 16 cores. One learner is kept for a GPU, --max-live, a tracker or
videos, and async envs; `--learners K` chooses K (`1`: one program, as `jaxlander.train` runs it)."""

from __future__ import annotations

import math
from dataclasses import dataclass

# Agents, and sub-envs, per learner program (BENCHMARKS.md, "Scaling"): a program's fixed cost per
# vector step (the host loop, dispatch, the act call) is spread over its agents, but past about 5
# agents the gain per core is small, and a second core gives up to 2x.
CHUNK_AGENTS = 5
CHUNK_ROWS = 20


def chunk_width(num_envs: int) -> int:
    """The most agents of `num_envs` sub-envs each that one learner program holds."""
    return max(1, min(CHUNK_AGENTS, CHUNK_ROWS // max(1, num_envs)))


@dataclass(frozen=True)
class LearnerPlan:
    """K learner programs (`widths`: agents in each), `at_once` of them side by side on
    `cores_each` cores each, out of `cores`; `why` says which rule chose K."""

    widths: tuple
    cores: int
    why: str

    @property
    def learners(self) -> int:
        return len(self.widths)

    @property
    def at_once(self) -> int:
        return min(self.learners, max(1, self.cores))

    @property
    def cores_each(self) -> int:
        return max(1, self.cores // self.learners)

    def describe(self) -> dict:
        """For summary.json's "placement"."""
        return {
            "learners": self.learners,
            "chunk_widths": list(self.widths),
            "at_once": self.at_once,
            "cores_each": self.cores_each,
            "cores": self.cores,
            "why": self.why,
        }


def balanced(agents: int, k: int) -> tuple:
    """`agents` cut into `k` chunks whose sizes differ by at most one, largest first (as
    runtime.shards.split cuts them)."""
    size, extra = divmod(agents, k)
    return tuple(size + (i < extra) for i in range(k))


def decide(
    agents: int, num_envs: int, cores: int, requested: int | None = None, single_because: str | None = None
) -> LearnerPlan:
    """The learner plan of a run of `agents` agents with `num_envs` sub-envs each on `cores` allowed
    cores. requested: --learners K (at most one per agent). single_because: why this run keeps one
    learner (a GPU, --max-live, a tracker, ...), or None."""
    if requested is not None:
        k = max(1, min(int(requested), agents))
        return LearnerPlan(balanced(agents, k), cores, f"--learners {requested}")
    if single_because:
        return LearnerPlan((agents,), cores, f"one learner: {single_because}")
    w = chunk_width(num_envs)
    k = math.ceil(agents / w)
    if k == 1:
        return LearnerPlan(
            (agents,),
            cores,
            f"{agents} agent{'s' * (agents != 1)} of {num_envs} sub-env"
            f"{'s' * (num_envs != 1)} fit one learner program (at most {w} agents)",
        )
    return LearnerPlan(
        balanced(agents, k),
        cores,
        f"ceil({agents} agents / {w} per learner) = {k} learners (at most {CHUNK_AGENTS} agents and "
        f"{CHUNK_ROWS} sub-envs per program, {num_envs} per agent); the core count decides only "
        f"how many run at once",
    )
