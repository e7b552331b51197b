"""The env worker's prefetch rule: after a vector step, start the next env step at once, so the
worker process steps the envs while this process does the step's bookkeeping.

Only when that step can change nothing the envs depend on: no episode ended (so no agent stops),
no agent diverged or reaches --total-steps or its next evaluation (--solved-by eval may stop it),
no checkpoint is due (a snapshot needs the envs at rest), no stop signal, no callback may stop an
agent at a log point, and no waiting agent starts (--max-live). So the loop never ends with a step
in flight. The rule exists only for runs whose envs step in env workers without --overlap.
"""

from __future__ import annotations


class Prefetch:
    """The prefetch rule of run `run` (a loop._Run with env workers)."""

    def __init__(self, run):
        self.run = run

    def may(self, step, finite, active) -> bool:
        """Whether the env step after `step` (a slots.EnvStep; `finite`, `active`: per slot) may
        start now, with the actions just returned."""
        run = self.run
        if step.done.any() or run.stop_signal is not None or finite.min() < 0.5:
            return False
        schedule = run.schedule
        if not schedule.envs_may_run_ahead(active):
            return False
        if run.callbacks and schedule.slot_steps >= schedule.next_log:  # a callback may stop agents
            return False
        records, n, next_stop = run.records, run.n, run.evals.next_stop
        return not any(active[p] and records[g].env_steps + n >= next_stop(g) for p, g in enumerate(run.slots.index))
