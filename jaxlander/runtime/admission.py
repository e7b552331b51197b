"""Which agents hold the slots of a run's program: under --max-live, waiting agents start in the
slots of stopped ones, each exactly as it would start alone (its own seeded sub-envs, its first
actions from a population of one); otherwise, with Execution.compact, a program whose agents have
mostly stopped shrinks to those still training (at least 2 stay, so it remains vmapped).

`Admission` is wired into a run (runtime/loop.py's `_Run`) as `Tuning` is: the loop calls
`after_step` once per vector step, and `start_waiting` where a step left every slot stopped. The
waiting agents, in start order, are the schedule's (`Schedule.waiting`), which a checkpoint saves.
"""

from __future__ import annotations

import numpy as np

from jaxlander.population.vmapped import Population


class Admission:
    """Waiting agents into freed slots, or compaction, for run `run` (a loop._Run)."""

    def __init__(self, run):
        self.run = run
        self.solo = Population(run.population.algorithm, 1, run.execution.devices)  # a waiting agent's first actions
        self.compact = run.execution.compact

    def after_step(self) -> None:
        """--max-live: start waiting agents in freed slots; else compact a half-stopped program."""
        run = self.run
        if not run.schedule.waiting and (not self.compact or len(run.slots.index) < 4):
            return  # nothing to start, and too few slots to compact
        active = run._active()
        if run.schedule.waiting and not active.all():
            self.start_waiting()
        elif self.compact and active.any() and 2 * active.sum() <= len(active) and len(active) >= 4:
            # Not once every agent has stopped: the loop ends now, and a smaller program buys nothing.
            # At least 2 stay, so the program remains vmapped (a population of one rounds differently).
            keep = list(np.flatnonzero(active))
            keep += [i for i in range(len(active)) if not active[i]][: max(0, 2 - len(keep))]
            run.slots.take(np.array(sorted(keep)), run._make_envs)

    def start_waiting(self) -> None:
        """Start the next waiting agents in the slots of stopped ones, each as it would start alone."""
        run = self.run
        wall = run.clock.wall()
        if run.tuning is not None:
            run.tuning.tell_stopped()  # before a slot's stopped agent leaves it
        for p in np.flatnonzero(~run._active()):
            g = self._next_waiting()
            if g is None:
                break
            run.slots.put(int(p), g, run.records[g].seed, run.agent_configs[g].eps_start, self.solo)
            run.records[g].started_wall_s = wall

    def _next_waiting(self) -> int | None:
        """The next waiting agent that starts (a trial whose params break a rule is failed and passed)."""
        run = self.run
        while run.schedule.waiting:
            g = run.schedule.waiting.pop(0)
            if run.tuning is None or run.tuning.configure(g):
                return g
        return None
