"""Evaluation during training (jaxlander/runtime/evaluation.py): it changes no training result, logs
evals.csv, keeps each agent's best params (on resume too), reports them in summary.json and to
load_policy/evaluate, stops agents with --solved-by eval, and warns of diverging Q-values."""

import csv
import json

import jax
import numpy as np
import pytest
from scripted_envs import LOUD_ID, REWARDED_ID
from support import pinned_config
from test_resume import assert_same_run, read_rows, rewind, without

import jaxlander
from jaxlander import cli
from jaxlander.api.trained import PolicyError, load_policies
from jaxlander.api.training import resume, train
from jaxlander.config import ConfigError, Execution, validate
from jaxlander.runtime import checkpoint, evaluation
from jaxlander.runtime.evaluation import Evaluation, best_params
from jaxlander.runtime.loop import EVAL_SEED
from jaxlander.runtime.records import AgentRecord
from jaxlander.runtime.episodes import evaluate_policies
from jaxlander.runtime.runlog import EVAL_COLUMNS, postfix

EVERY = 300
BASE = pinned_config(
    buffer_size=2000,
    learning_starts=100,
    batch_size=32,
    hidden=(16, 16),
    seeds=(0, 1, 2),
    total_steps=1200,
    log_every=300,
    eval_episodes=3,
)
WITH_EVAL = BASE.replace(eval_every=EVERY, eval_during_episodes=2)
CHECKPOINTS = Execution(checkpoint_every=EVERY, keep_checkpoints=100)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same config trained without and with evaluation; the sizes of the evaluation calls."""
    out = tmp_path_factory.mktemp("evals")
    calls = []
    real = evaluation.evaluate

    def counting(population, params, *args, **kw):
        calls.append(jax.tree.leaves(params)[0].shape[0])
        return real(population, params, *args, **kw)

    train(BASE, out=out / "off", execution=CHECKPOINTS)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(evaluation, "evaluate", counting)
        result = train(WITH_EVAL, out=out / "on", execution=CHECKPOINTS)
    return out / "off", out / "on", result, calls


@pytest.mark.slow
def test_evaluation_changes_no_training_result(runs):
    off, on, _, _ = runs
    assert not (off / "evals.csv").exists()
    assert without(read_rows(off, "episodes.csv"), "wall_s") == without(read_rows(on, "episodes.csv"), "wall_s")
    assert without(read_rows(off, "metrics.csv"), "wall_s", "env_steps_per_s") == without(
        read_rows(on, "metrics.csv"), "wall_s", "env_steps_per_s"
    )
    a, b = checkpoint.load_latest(off), checkpoint.load_latest(on)
    for x, y in zip(jax.tree.leaves(a.state), jax.tree.leaves(b.state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow
def test_evals_csv_and_one_vmapped_call_per_evaluation(runs):
    _, on, _, calls = runs
    with open(on / "evals.csv", newline="") as f:
        assert next(csv.reader(f)) == EVAL_COLUMNS
    rows = read_rows(on, "evals.csv")
    steps = list(range(EVERY, BASE.total_steps + 1, EVERY))
    assert [(int(r["agent"]), int(r["env_steps"])) for r in rows] == [(g, s) for s in steps for g in range(3)]
    episodes = {(int(r["agent"]), int(r["env_steps"])): int(r["episode"]) for r in rows}
    for r in read_rows(on, "episodes.csv"):  # `episode`: the episodes the agent had finished by then
        for (g, s), n in episodes.items():
            if int(r["agent"]) == g and int(r["env_steps"]) <= s:
                assert int(r["episode"]) <= n
    # Four evaluations of the three agents together, then the final evaluations (final and best params).
    assert calls == [3] * len(steps) + [3, 3]


@pytest.mark.slow
def test_summary_and_the_best_params(runs):
    _, on, result, _ = runs
    rows = read_rows(on, "evals.csv")
    summary = json.loads((on / "summary.json").read_text())
    best_policies, final_policies = load_policies(on, "best"), load_policies(on)
    assert [p.params_source for p in final_policies] == ["best"] * 3  # the default: best where it exists
    final_policies = load_policies(on, "final")
    best_returns = evaluate_policies(best_policies, BASE.eval_episodes, seed=EVAL_SEED)
    final_returns = evaluate_policies(final_policies, BASE.eval_episodes, seed=EVAL_SEED)
    for g, a in enumerate(summary["agents"]):
        mine = [r for r in rows if int(r["agent"]) == g]
        top = max(mine, key=lambda r: float(r["eval_mean"]))  # the first of equal means
        assert a["best_eval_mean"] == pytest.approx(float(top["eval_mean"]), abs=1e-3)
        assert a["best_eval_env_steps"] == int(top["env_steps"])
        assert a["eval_params"] == "best"
        assert a["eval_mean"] == pytest.approx(float(np.mean(best_returns[g])))
        assert a["final_eval_mean"] == pytest.approx(float(np.mean(final_returns[g])))
        # The best params are the agent's params at that evaluation (the checkpoint saved there).
        at = checkpoint.load(on / "checkpoints" / f"ckpt-{a['best_eval_env_steps']:012d}")
        for x, y in zip(jax.tree.leaves(at.state.params), jax.tree.leaves(best_policies[g].params)):
            np.testing.assert_array_equal(np.asarray(x)[g], np.asarray(y))
    assert result.summary == summary


@pytest.mark.slow
def test_resume_keeps_evals_and_best_params_exactly(tmp_path):
    cfg = WITH_EVAL.replace(seeds=(0, 1))
    train(
        cfg, out=tmp_path / "run", execution=CHECKPOINTS.replace(checkpoint_every=250)
    )  # checkpoints between evaluations
    steps = sorted(int(p.name.split("-")[1]) for p in checkpoint.checkpoints(tmp_path / "run"))
    for step in (steps[1], steps[-2]):  # 500 (one evaluation done), 1000 (three)
        copy = tmp_path / f"copy-{step}"
        rewind(tmp_path / "run", copy, step)
        resume(copy)
        assert_same_run(tmp_path / "run", copy)
        assert without(read_rows(tmp_path / "run", "evals.csv"), "wall_s") == without(
            read_rows(copy, "evals.csv"), "wall_s"
        )
        a, b = checkpoint.load_latest(tmp_path / "run"), checkpoint.load_latest(copy)
        for x, y in zip(
            jax.tree.leaves(best_params(a.host_arrays, a.state.params)),
            jax.tree.leaves(best_params(b.host_arrays, b.state.params)),
        ):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow
def test_solved_by_eval_stops_the_agent_at_its_first_good_evaluation(tmp_path):
    """On the scripted env (return = rewarded actions, at most 10), an agent stops at the first
    greedy evaluation whose mean reaches the threshold: not before, and not later."""
    cfg = pinned_config(
        env_id=REWARDED_ID,
        hidden=(16,),
        buffer_size=2000,
        learning_starts=64,
        batch_size=32,
        lr=3e-3,
        eps_decay=0.99,
        total_steps=5000,
        stop_when_solved=True,
        solved_threshold=9.0,
        solved_by="eval",
        eval_every=200,
        eval_during_episodes=2,
        eval_episodes=0,
    )
    result = train(cfg, out=tmp_path / "run")
    rec = result.agents[0]
    rows = read_rows(tmp_path / "run", "evals.csv")
    means = [float(r["eval_mean"]) for r in rows]
    assert rec.solved_env_steps is not None and means[-1] >= 9.0 and all(m < 9.0 for m in means[:-1])
    assert rec.solved_env_steps == rec.env_steps == int(rows[-1]["env_steps"]) < cfg.total_steps
    assert rec.solved_episode == int(rows[-1]["episode"])


def test_eval_score_is_the_mean_less_z_standard_errors():
    assert evaluation.eval_score(200.0, 30.0, 10, 2.0) == pytest.approx(200.0 - 2 * 30.0 / 3.0)
    assert evaluation.eval_score(187.5, 55.0, 10, 0.0) == 187.5  # z 0: the mean itself, bit for bit


def test_lcb_score_decides_the_stop_and_the_best_params():
    """With --eval-lcb-z 2 an evaluation counts by mean − 2 std / sqrt(n − 1): four episodes
    300, 300, 100, 100 (mean 200, std 100: score 200 − 200/√3 = 84.5) neither solve nor stay best
    once 215, 225, 215, 225 come (mean 220, std 5: score 214.2, solved); a later 400, 400, 0, 400
    (mean 300, std 173.2: score 100) has the higher mean but is not the best."""
    from jaxlander.algorithms.dqn import make_agent
    from jaxlander.population.vmapped import Population

    cfg = pinned_config(
        hidden=(8,), eval_every=100, eval_during_episodes=4, solved_by="eval", eval_lcb_z=2.0, stop_when_solved=True
    )
    rec = AgentRecord(0, 0, cfg)
    ev = Evaluation(cfg, Population(make_agent(cfg, 8, 4), 1), None, [rec], [cfg], print)
    rec.env_steps = 100
    assert ev._record(rec, np.array([300.0, 300.0, 100.0, 100.0]), 1.0)
    assert rec.solved_episode is None and rec.active and rec.best_eval_score == pytest.approx(200 - 200 / 3**0.5)
    rec.env_steps = 200
    assert ev._record(rec, np.array([215.0, 225.0, 215.0, 225.0]), 2.0)
    assert rec.solved_env_steps == 200 and not rec.active
    assert (rec.best_eval_mean, rec.best_eval_env_steps) == (220.0, 200)
    assert rec.best_eval_score == pytest.approx(220 - 10 / 3**0.5)
    rec.env_steps = 300
    assert not ev._record(rec, np.array([400.0, 400.0, 0.0, 400.0]), 3.0)
    assert (rec.eval_mean, rec.best_eval_mean, rec.best_eval_env_steps) == (300.0, 220.0, 200)


@pytest.mark.slow
def test_eval_starts_skips_the_early_evaluations_and_keeps_the_later_ones_exactly(runs, tmp_path):
    """--eval-starts 500 with --eval-every 300: the first evaluation is at 600, and the ones at 600,
    900 and 1200 are those of the run that evaluated from 300 (the same start states), as is training."""
    _, on, _, _ = runs
    train(WITH_EVAL.replace(eval_starts=500), out=tmp_path / "late", execution=CHECKPOINTS)
    late = without(read_rows(tmp_path / "late", "evals.csv"), "wall_s")
    assert late == without([r for r in read_rows(on, "evals.csv") if int(r["env_steps"]) >= 600], "wall_s")
    assert sorted({int(r["env_steps"]) for r in late}) == [600, 900, 1200]
    for name, timing in (("episodes.csv", ("wall_s",)), ("metrics.csv", ("wall_s", "env_steps_per_s"))):
        assert without(read_rows(tmp_path / "late", name), *timing) == without(read_rows(on, name), *timing)


def test_a_record_from_before_the_score_takes_its_best_mean_as_its_score():
    rec = AgentRecord(0, 0, pinned_config())
    saved = {k: v for k, v in rec.to_json().items() if k != "best_eval_score"}
    saved.update(best_eval_mean=123.5, best_eval_env_steps=40_000)
    rec.load_json(saved)
    assert (rec.best_eval_score, rec.best_eval_mean) == (123.5, 123.5)


def _watch(gamma=0.9):
    records = [AgentRecord(g, g, pinned_config(gamma=gamma)) for g in range(2)]
    messages = []
    ev = Evaluation(pinned_config(gamma=gamma), None, None, records, [r.config for r in records], messages.append)
    return ev, records, messages


def test_divergence_warning_once_per_agent_naming_it_and_the_step():
    """max|r| 1 and γ 0.9 allow |Q| up to 10 x 1 / 0.1 = 100: agent 1 at Q 150 is warned of once."""
    ev, records, messages = _watch()
    records[0].env_steps = records[1].env_steps = 40
    stepped = np.array([True, True])
    ev._watch([0, 1], np.array([0.5, -1.0, 0.25, 1.0]), np.array([99.0, -150.0]), stepped)
    assert len(messages) == 1 and "agent 1 (seed 1)" in messages[0] and "env step 40" in messages[0]
    assert "exceeds 10 x max|r| / (1 - gamma) = 100" in messages[0]
    records[1].env_steps = 44
    ev._watch([0, 1], np.array([0.5, -1.0, 0.25, 1.0]), np.array([99.0, -1e9]), stepped)
    assert len(messages) == 1  # once
    ev._watch([1, 0], np.zeros(4), np.array([1e9, 101.0]), stepped)  # slots swapped (compaction, --max-live)
    assert len(messages) == 2 and "agent 0 (seed 0)" in messages[1] and "101" in messages[1]
    assert ev.host_arrays()["q_warned"].tolist() == [True, True]


def test_divergence_watch_needs_a_reward_and_skips_agents_that_did_not_step():
    ev, records, messages = _watch()
    ev._watch([0, 1], np.zeros(4), np.array([1e6, 1e6]), np.array([True, True]))  # no reward seen yet: no scale
    ev._watch([0, 1], np.array([1.0, 1.0, 1.0, 1.0]), np.array([1e6, 1e6]), np.array([True, False]))
    assert len(messages) == 1 and "agent 0" in messages[0]
    assert ev.max_reward.tolist() == [1.0, 0.0]


@pytest.mark.slow
def test_divergence_warning_in_a_training_run(capfd):
    """DQN without a target net on observations of size 1000, bootstrapping on every step (the
    episodes only truncate), at lr 0.01: |Q| runs past 10 x 1 / (1 - 0.99) = 1000 within a few dozen
    steps (and on to ~1e7), and stderr says so once."""
    cfg = pinned_config(
        env_id=LOUD_ID,
        hidden=(16,),
        buffer_size=500,
        learning_starts=32,
        batch_size=32,
        lr=0.01,
        loss="mse",
        target_update="none",
        algo="dqn",
        total_steps=200,
        eval_episodes=0,
    )
    train(cfg)
    err = capfd.readouterr().err
    assert err.count("may be diverging") == 1, err
    assert "agent 0 (seed 0) may be diverging at env step" in err


@pytest.mark.parametrize(
    "changes, fragment",
    [
        (dict(eval_every=-1), "--eval-every must be >= 0"),
        (dict(eval_every=100, eval_during_episodes=0), "--eval-during-episodes must be >= 1"),
        (dict(solved_by="eval"), "--solved-by eval needs --eval-every"),
        (dict(solved_by="greedy"), "--solved-by must be one of train, eval"),
        (dict(params="last"), "--params must be one of best, final"),
        (dict(eval_starts=-5), "--eval-starts must be >= 0"),
        (dict(eval_lcb_z=-1.0), "--eval-lcb-z must be a number >= 0"),
        (dict(eval_lcb_z=float("nan")), "--eval-lcb-z must be a number >= 0"),
        (
            dict(eval_every=100, eval_lcb_z=2.0, eval_during_episodes=1),
            "--eval-lcb-z needs --eval-during-episodes >= 2",
        ),
    ],
)
def test_bad_evaluation_settings_are_one_line(changes, fragment):
    with pytest.raises(ConfigError, match=fragment.replace("|", r"\|")) as info:
        validate(pinned_config(**changes))
    assert "\n" not in str(info.value)


@pytest.mark.slow
def test_cli_train_and_evaluate_with_best_params(runs, tmp_path, capsys):
    off, on, _, _ = runs
    assert cli.main(["evaluate", str(on), "--episodes", "2", "--params", "final"]) == 0
    assert [a["params"] for a in json.loads(capsys.readouterr().out)["agents"]] == ["final"] * 3
    assert cli.main(["evaluate", str(on), "--episodes", "2"]) == 0
    assert [a["params"] for a in json.loads(capsys.readouterr().out)["agents"]] == ["best"] * 3
    assert cli.main(["evaluate", str(off), "--episodes", "2", "--params", "best"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "agent 0" in err and "no best params" in err
    assert [p.params_source for p in load_policies(off)] == ["final"] * 3
    with pytest.raises(PolicyError, match="did not evaluate during training"):
        jaxlander.load_policy(off, params="best")
    code = cli.main(
        ["train", "--eval-every", "0", "--out", str(tmp_path / "x"), "--no-progress"]
    )  # the fast preset's --solved-by eval
    err = capsys.readouterr().err
    assert code == 2 and "--solved-by eval needs --eval-every" in err and "add --solved-by train" in err
    assert not (tmp_path / "x").exists()


def test_progress_bar_shows_the_latest_evaluation():
    rec = AgentRecord(0, 3, pinned_config(), returns=[1.0], eval_mean=187.4)
    rec.last100.append(1.0)
    assert "s3: ep 1 ε 0.50 m100 1 eval 187" in postfix([rec], np.array([0.5]), 10.0, False)
    assert "eval" not in postfix([AgentRecord(0, 3, pinned_config())], np.array([0.5]), 10.0, False)


class _Log:
    def __init__(self):
        self.rows = []

    def evaluation(self, rec, wall):
        self.rows.append((rec.index, rec.env_steps, rec.eval_mean))


@pytest.mark.slow
def test_agents_at_different_evaluation_numbers_each_get_their_own_episodes_and_only_improvements_are_kept():
    """--max-live can make two agents due at once at different evaluation numbers: each is then
    evaluated on its own number's start states, and only an agent that improved gets new best params."""
    from jaxlander.envs.vector import check_env
    from jaxlander.algorithms.dqn import make_agent
    from jaxlander.population.vmapped import Population
    from jaxlander.runtime.slots import Slots

    spec = check_env("CartPole-v1")
    cfg = pinned_config(seeds=(0, 1), hidden=(8,), buffer_size=100, eval_every=100, eval_during_episodes=2)
    pop = Population(make_agent(cfg, spec.obs_dim, spec.num_actions), 2)
    state = pop.init_from_seeds(cfg.seeds)
    slots = Slots(pop, [1, 0], None, pop.pack(state), np.zeros((2, 4)), np.zeros((2, 1)), np.zeros(2), 1)
    records = [AgentRecord(g, s, cfg) for g, s in enumerate(cfg.seeds)]
    records[0].env_steps, records[1].env_steps, records[1].evals = 100, 200, 1
    records[0].best_eval_mean = records[0].best_eval_score = np.inf  # agent 0 cannot improve
    ev = Evaluation(cfg, pop, spec, records, [cfg, cfg], print)
    log = _Log()
    ev.evaluate_slots(slots, [0, 1], log, 0.0)
    for g, number in ((1, 1), (0, 0)):  # slot 0 holds agent 1 (at its 2nd evaluation), slot 1 agent 0
        one = jax.tree.map(lambda x, s=1 - g: x[s : s + 1], state.params)
        want = evaluation.evaluate(pop, one, spec, 2, agent_seeds=[g], stream=evaluation.STREAM + number)
        assert records[g].eval_mean == pytest.approx(float(np.mean(want)))
    assert sorted(log.rows) == [(0, 100, records[0].eval_mean), (1, 200, records[1].eval_mean)]
    assert [r.evals for r in records] == [1, 2] and records[1].best_eval_env_steps == 200
    for b, p in zip(jax.tree.leaves(ev.best), jax.tree.leaves(state.params)):
        np.testing.assert_array_equal(np.asarray(b)[1], np.asarray(p)[0])  # agent 1's (slot 0's) params, improved
        assert not np.asarray(b)[0].any()  # agent 0 did not improve: still nothing kept
