"""How many learner programs a run's population trains in, and how many run at once: the rule of
"Every core learns" (README "Scaling up"; the measurements in BENCHMARKS.md, issue 29).

A learner is compute-bound per sub-env: on one core a vmapped program of 8 report-preset agents
(1 env each) computes only 1.23x faster than one agent (benchmarks/throughput.py), and 10
fast-preset agents (4 envs each) in one program train slower in aggregate than one alone (1,628
against 1,906 env steps/s, DESIGN.md). A second core, by contrast, nearly doubles the rate: 8
report agents as 2 processes of 4 ran 1.4-1.6x faster than one program on this 2-core machine
(issue 29). So a population wider than one chunk of CHUNK_ROWS sub-envs is cut into chunks of
at most `chunk_width` agents, each its own learner process (a local shard, study/local.py), and
the cores run as many chunks at once as they hold. benchmarks/widths.py measures one core's rate
by program width on another machine.

The rule, from the agents A, the sub-envs per agent N and the allowed cores C:

    width W    = max(1, min(CHUNK_AGENTS, CHUNK_ROWS // N))   agents per learner program, from measurement
    learners K = ceil(A / W)                      chunks of sizes within one of each other
    at once    = min(K, C), each on max(1, C // K) cores (its loop, and env workers if it has 2+)

K and the chunk widths depend on A and N only, never on C: an agent's floats depend on the width
of the program it runs in (population/vmapped.py), so the same command gives the same
episodes.csv on 1, 2 or 16 cores; the cores only decide how many chunks run side by side. A run
of K = 1 is today's run: one program, its loop on one core and its envs in a worker process.

One learner is kept (today's placement) where the run asked for something only one process
gives: a GPU (one wide program is what it is for), --max-live (the user chose the width), a
tracker or videos, async envs. `--learners K` chooses K by hand; `--learners 1` is today's run,
bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# Agents, and sub-envs, per learner program (BENCHMARKS.md, issue 29): a program's fixed cost per
# vector step (the host loop, dispatch, the act call) is spread over its agents, so a program of
# one fast-preset agent ran at 423-847 env steps/s on a core where one of 10 ran at 1,731; past
# about 5 agents the gain per core is small (8 report agents: 1.23x one, learner alone), and a
# second core gives up to 2x (8 report agents as 2 programs of 4 on 2 cores: 1.5x).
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
