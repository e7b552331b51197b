"""Evaluation during training, the best params, the final evaluation, and the divergence warning.

"Solved" by the mean of the last 100 ε-greedy episodes says little about the greedy agent at that
moment (BENCHMARKS.md, "Learning results"). So every `--eval-every` env steps an agent plays
`--eval-during-episodes` greedy episodes on evaluation envs of its own, and its best params by
score are kept on the device. The score is the mean or, with --eval-lcb-z z, the mean less z
standard errors, so a few lucky episodes neither stop an agent (--solved-by eval) nor become its best.

- The evaluation envs are seeded from a stream of their own (episodes.evaluate), and evaluating
  reads the params without touching the agent state or its keys: training results are unchanged.
- Agents due at the same vector step are evaluated together in one vmapped call.
- The bookkeeping lives in the agents' records and the checkpoint's host arrays, so a resumed
  run evaluates, keeps and warns exactly as an uninterrupted one."""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxlander.runtime.heartbeat import Heartbeat
from jaxlander.runtime.records import StopRules, mark_solved
from jaxlander.runtime.episodes import evaluate, make_eval_act

STREAM = 1000  # evaluation k of an agent resets its envs from stream STREAM + k (training is 0, the final 1)
BEST = "best_params."  # host-array key prefix of the best params' leaves
Q_FACTOR = 10.0  # warn when |mean Q| > Q_FACTOR * max|r| / (1 - γ)


class FinalEval(NamedTuple):
    """The final evaluation: returns (P, episodes) of the params --params selects (`sources`:
    "best" or "final" per agent) and of the final params."""

    returns: np.ndarray
    final: np.ndarray
    sources: list


@jax.jit
def _keep_best(best, params, agents, improved):
    """`best` (stacked over every agent) with the params of the slots that `improved` put at their
    agents' rows (`agents`, one per slot)."""

    def put(b, p):
        mask = improved.reshape((-1,) + (1,) * (p.ndim - 1))
        return b.at[agents].set(jnp.where(mask, p, b[agents]))

    return jax.tree.map(put, best, params)


class Evaluation:
    """The evaluations during training and the divergence watch of a run's agents (global order)."""

    def __init__(self, config, population, spec, records, agent_configs, warn, heartbeat: Heartbeat | None = None):
        self.config, self.spec, self.records, self.warn = config, spec, records, warn
        self.heartbeat = heartbeat if heartbeat is not None else Heartbeat(None)
        self.population, self.every = population, config.eval_every
        # The first evaluation: the first multiple of --eval-every at or past --eval-starts.
        self.first = max(1, -(-config.eval_starts // self.every)) * self.every if self.every else math.inf
        self.rules = StopRules.of(config)
        self.act = make_eval_act(population) if self.every else None
        self.best = None  # stacked params of every agent, zeros until its first evaluation
        if self.every:
            template = population.params_template()
            self.best = jax.tree.map(lambda x: jnp.zeros((len(records),) + x.shape, x.dtype), template)
        gamma = np.array([m.gamma for m in agent_configs], np.float64)
        self.horizon = np.divide(Q_FACTOR, 1.0 - gamma, out=np.full_like(gamma, np.inf), where=gamma < 1.0)
        self.max_reward = np.zeros(len(records))  # max |r| each agent has seen
        self.warned = np.zeros(len(records), bool)
        self.limit = self._limits()
        self.on_score = None  # on_score(record, score, wall) after each evaluation (a tune's report), if set

    def set_gamma(self, g: int, gamma: float) -> None:
        """Agent `g`'s γ decided as it starts (a tune's trial): its divergence bound follows it."""
        self.horizon[g] = Q_FACTOR / (1.0 - gamma) if gamma < 1.0 else np.inf
        self.limit[g] = self._limits(slice(g, g + 1))[0]

    def next_at(self, g: int) -> float:
        """The env step of agent `g`'s next evaluation (inf without evaluations)."""
        return max(self.first, (self.records[g].evals + 1) * self.every) if self.every else math.inf

    def number(self, rec) -> int:
        """The number of agent `rec`'s next evaluation: its start states are stream STREAM + number.
        Evaluations skipped before --eval-starts keep their numbers, so the later ones play the
        start states they would have played without the skip."""
        return max(rec.evals, self.first // self.every - 1)

    def next_stop(self, g: int) -> float:
        """The env step of agent `g` from which a step may stop it: its --total-steps, or its next
        evaluation (--solved-by eval)."""
        return min(self.config.total_steps, self.next_at(g))

    # ---- each vector step ------------------------------------------------------------------------
    def after_step(self, slots, reward: np.ndarray, out, stepped: np.ndarray, log, wall: float) -> None:
        """After a vector step's accounting: watch Q against the rewards, evaluate the agents due."""
        self._watch(slots.index, reward, out["q_mean"], stepped)
        if self.every:
            due = [p for p, g in enumerate(slots.index) if stepped[p] and self.records[g].env_steps >= self.next_at(g)]
            if due:
                self.evaluate_slots(slots, due, log, wall)

    def _limits(self, agents=slice(None)) -> np.ndarray:
        """The warning bound Q_FACTOR × max|r| / (1 − γ) of `agents` (default all); inf until an
        agent has seen a reward."""
        seen = self.max_reward[agents]
        with np.errstate(invalid="ignore"):  # 0 x inf (gamma 1, no reward yet): the where keeps inf
            return np.where(seen > 0, seen * self.horizon[agents], np.inf)

    def _watch(self, index: list, reward: np.ndarray, q_mean: np.ndarray, stepped: np.ndarray) -> None:
        """Warn once per agent whose |mean Q| exceeds Q_FACTOR × max|r| / (1 − γ), max|r| of the
        rewards it has seen. Two tests a step, each a few array calls: the watch runs every vector
        step (the report's study: 1.9 M of them), so it keeps the bounds instead of recomputing them."""
        idx = np.asarray(index)
        seen = self.max_reward[idx]
        per_slot = np.abs(reward).reshape(len(index), -1).max(axis=1)
        grew = stepped & (per_slot > seen)
        if grew.any():
            self.max_reward[idx] = np.where(grew, per_slot, seen)
            self.limit[idx] = self._limits(idx)
        q = np.abs(q_mean)
        limit = self.limit[idx]
        if not (q > limit).any():
            return
        for p in np.flatnonzero(stepped & (q > limit) & ~self.warned[idx]):
            g = index[p]
            rec, self.warned[g] = self.records[g], True
            self.warn(
                f"agent {g} (seed {rec.seed}) may be diverging at env step {rec.env_steps}: its |mean Q| "
                f"{q[p]:.3g} exceeds {Q_FACTOR:g} x max|r| / (1 - gamma) = {limit[p]:.3g} "
                f"(max|r| {self.max_reward[g]:.3g} so far)"
            )

    def evaluate_slots(self, slots, due: list, log, wall: float) -> None:
        """Evaluate the agents of slots `due` in one vmapped call; keep each one's best params,
        log a row of evals.csv each, and apply --solved-by eval."""
        # (slots, ...); read before the next donation
        params = slots.population.params(slots.population.unpack(slots.packed))
        agents = [slots.index[p] for p in due]
        recs = [self.records[g] for g in agents]
        if (
            len({self.number(r) for r in recs}) > 1
        ):  # agents at different evaluation numbers (--max-live): one call each
            for p in due:
                self.evaluate_slots(slots, [p], log, wall)
            return
        with self.heartbeat.during("evaluating"):
            returns = evaluate(
                self.population,
                jax.tree.map(lambda x: x[np.asarray(due)], params),
                self.spec,
                self.config.eval_during_episodes,
                agent_seeds=[r.seed for r in recs],
                stream=STREAM + self.number(recs[0]),
                act=self.act,
                beat=self.heartbeat.beat,
            )
        improved = np.zeros(len(slots.index), bool)
        for p, rec, ret in zip(due, recs, returns):
            improved[p] = self._record(rec, ret, wall)
            log.evaluation(rec, wall)
            if self.on_score is not None:
                self.on_score(rec, eval_score(rec.eval_mean, rec.eval_std, len(ret), self.config.eval_lcb_z), wall)
        if improved.any():
            self.best = jax.block_until_ready(_keep_best(self.best, params, np.asarray(slots.index), improved))

    def _record(self, rec, returns: np.ndarray, wall: float) -> bool:
        """Enter an evaluation's returns in agent record `rec`; whether it is the agent's best so far."""
        rec.evals = rec.env_steps // self.every
        rec.eval_mean, rec.eval_std = float(np.mean(returns)), float(np.std(returns))
        score = eval_score(rec.eval_mean, rec.eval_std, len(returns), self.config.eval_lcb_z)
        rules = self.rules
        if (
            rules.solved_by == "eval"
            and rec.solved_episode is None
            and rules.solved_threshold is not None
            and score >= rules.solved_threshold
        ):
            mark_solved(rec, rules, rec.env_steps, wall)
        if rec.best_eval_score is None or score > rec.best_eval_score:
            rec.best_eval_mean, rec.best_eval_score, rec.best_eval_env_steps = rec.eval_mean, score, rec.env_steps
            return True
        return False

    # ---- checkpoints -------------------------------------------------------------------------------
    def host_arrays(self) -> dict:
        """What a checkpoint keeps of the evaluations (their records are the agents')."""
        out = {"max_abs_reward": self.max_reward, "q_warned": self.warned}
        if self.best is not None:
            out.update({f"{BEST}{i:04d}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(self.best))})
        return out

    def restore(self, arrays: dict) -> None:
        self.max_reward, self.warned = np.array(arrays["max_abs_reward"]), np.array(arrays["q_warned"])
        self.limit = self._limits()
        if self.best is not None:
            self.best = best_params(arrays, self.best)

    # ---- the end of the run ------------------------------------------------------------------------
    def final(self, params, seed: int) -> FinalEval | None:
        """The final `eval_episodes` greedy episodes of the final params (stacked, every agent) and,
        with --params best, of the best params of the agents that have them."""
        if self.config.eval_episodes <= 0:
            return None
        episodes, beat = self.config.eval_episodes, self.heartbeat.beat
        with self.heartbeat.during("evaluating"):
            final = evaluate(self.population, params, self.spec, episodes, seed=seed, beat=beat)
            has = [g for g, r in enumerate(self.records) if r.best_eval_mean is not None]
            sources, returns = ["final"] * len(self.records), final.copy()
            if self.config.params == "best" and has:
                best = jax.tree.map(lambda x: x[np.asarray(has)], self.best)
                returns[has] = evaluate(self.population, best, self.spec, episodes, seed=seed, beat=beat)
            for g in has:
                sources[g] = "best"
        return FinalEval(returns, final, sources)


def eval_score(mean: float, std: float, episodes: int, z: float) -> float:
    """An evaluation's score (--eval-lcb-z): its mean less z standard errors, std / sqrt(episodes - 1)
    with `std` the episodes' own (ddof 0); the mean itself when z is 0."""
    return mean - z * std / math.sqrt(max(episodes - 1, 1)) if z else mean


def best_params(arrays: dict, template):
    """The stacked best params in checkpoint host arrays `arrays`, shaped like `template`
    (None if the run kept none)."""
    leaves, treedef = jax.tree.flatten(template)
    if f"{BEST}0000" not in arrays:
        return None
    return jax.tree.unflatten(treedef, [jnp.asarray(arrays[f"{BEST}{i:04d}"]) for i in range(len(leaves))])
