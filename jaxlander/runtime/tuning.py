"""A tune's side of one run (runtime/loop.py's `_Run(trials=...)`).

The trials hook (api/trials.py, `jaxlander tune`) decides each agent's config as the agent starts
(an Optuna ask), hears each evaluation's score (and may prune the agent there), and is told each
stopped agent's result. `Tuning` is where the run meets it: the loop calls it at those moments and
holds nothing of the tune itself. A run without a tune has none, and its loop is unchanged.
"""

from __future__ import annotations

from jaxlander.config import Config
from jaxlander.population.vmapped import member
from jaxlander.runtime.records import AgentRecord


class Tuning:
    """The trials hook `hook`, wired into run `run` (a loop._Run)."""

    def __init__(self, run, hook):
        self.run, self.hook = run, hook
        run.evals.on_score = self.scored

    def configure(self, g: int) -> bool:
        """Agent `g` about to start: its config from the trials (an Optuna ask, or the trial a
        killed run had asked), its initial state made from it in place of the parked one. False:
        the trial failed at its ask (its params break a rule), and the agent never trains."""
        run = self.run
        cfg = self.hook.config_for(g, run.agent_configs[g])
        if cfg is None:
            run.records[g].active = False
            return False
        self._set_config(g, cfg)
        if run.slots is not None:  # at the start, Slots.fresh makes the first states from agent_configs
            run.slots.parked[g] = member(run.population.init_members([cfg]), 0)
        return True

    def restore(self, saved: dict | None) -> None:
        """The checkpoint's trials: each started agent gets its trial's config back."""
        for g, cfg in self.hook.restore(saved, self.run.agent_configs).items():
            self._set_config(g, cfg)

    def host_state(self) -> dict:
        return self.hook.host_state()

    def _set_config(self, g: int, cfg: Config) -> None:
        run = self.run
        run.agent_configs[g] = run.records[g].config = cfg
        run.evals.set_gamma(g, cfg.gamma)

    def scored(self, rec: AgentRecord, score: float, wall: float) -> None:
        """An evaluation of agent `rec` scored `score`: reported; a pruned trial stops here (one
        that this evaluation solved, --solved-by eval, has stopped already and is not pruned)."""
        if self.hook.report(rec, score, rec.active, wall):
            rec.active = False

    def tell_stopped(self) -> None:
        """Tell the trials of the slots' agents that stopped since the last call their result."""
        run = self.run
        for g in run.slots.index:
            rec = run.records[g]
            if not rec.active:
                self.hook.finished(rec, run.clock.wall())
