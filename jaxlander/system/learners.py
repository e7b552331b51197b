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
videos, and async envs; `--learners K` chooses K (`1`: one program, as `jaxlander.train` runs it).

Agents of several programs (config/programs.py: `--algo dqn c51`) get at least one learner per
program (`program_learners`); where one learner would be kept, one per program, one at a time."""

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
    limit: int | None = None  # at most this many at once (programs that would keep one learner: 1)
    programs: tuple = ()  # where the agents train as several programs: (label, agents, learners) each

    @property
    def learners(self) -> int:
        return len(self.widths)

    @property
    def at_once(self) -> int:
        return min(self.learners, max(1, self.cores), self.limit or self.learners)

    @property
    def cores_each(self) -> int:
        return max(1, self.cores // self.at_once) if self.limit else max(1, self.cores // self.learners)

    def describe(self) -> dict:
        """For summary.json's "placement"."""
        return {
            "learners": self.learners,
            "chunk_widths": list(self.widths),
            "at_once": self.at_once,
            "cores_each": self.cores_each,
            "cores": self.cores,
            "why": self.why,
            **({"at_most": self.limit} if self.limit else {}),
            **(
                {
                    "programs": [
                        {"program": name, "agents": list(agents), "learners": list(learners)}
                        for name, agents, learners in self.programs
                    ]
                }
                if self.programs
                else {}
            ),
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


def program_learners(
    sizes: list, num_envs: list, cores: int, requested: int | None = None, single_because: str | None = None
) -> tuple:
    """(K learners, at most this many at once or None, why) for agents that train as several
    programs of `sizes` agents and `num_envs` sub-envs each (the module's docstring says how)."""
    agents, n = sum(sizes), len(sizes)
    if requested is not None and int(requested) >= n:
        return min(int(requested), agents), None, f"--learners {requested}, at least one per program ({n} programs)"
    if requested is not None:
        k = max(1, int(requested))
        return n, k, f"--learners {requested}: one learner per program ({n} programs), {k} at once"
    if single_because:
        return n, 1, f"one learner per program ({n} programs), one after another: {single_because}"
    counts = [decide(a, e, cores).learners for a, e in zip(sizes, num_envs)]
    return (
        sum(counts),
        None,
        f"{n} programs of {', '.join(map(str, sizes))} agents: "
        + " + ".join(f"ceil({a} / {chunk_width(e)})" for a, e in zip(sizes, num_envs))
        + f" = {sum(counts)} learners (at most {CHUNK_AGENTS} agents and {CHUNK_ROWS} sub-envs per program); "
        f"the core count decides only how many run at once",
    )
