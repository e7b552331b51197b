"""The merged summary's timings (study/merged.py), computed by hand from fake shard summaries: the
shards laid out `at_once` side by side, as the local launcher runs them, so that wall_s is the
run's, compile_s a part of it and env_steps_per_s a rate over it."""

import json

import pytest

from jaxlander.config import Config
from jaxlander.runtime.shards import STUDY_FILE, Study
from jaxlander.study.merged import merged_summary, timings

# Two learners: A (6,000 env steps at 250/s) and B (4,000 at 200/s), and a third, C.
A = {"wall_s": 30.0, "compile_s": 4.0, "env_steps": 6000, "env_steps_per_s": 250.0}
B = {"wall_s": 20.0, "compile_s": 3.0, "env_steps": 4000, "env_steps_per_s": 200.0}
C = {"wall_s": 15.0, "compile_s": 2.0, "env_steps": 3000, "env_steps_per_s": 150.0}


def test_learners_side_by_side_take_the_longest_ones_wall_and_compile_and_add_their_rates():
    t = timings([A, B], at_once=2)
    assert t["wall_s"] == 30.0 and t["compile_s"] == 4.0  # A's: the compile inside the wall time, not 4 + 3
    assert t["env_steps_per_s"] == pytest.approx(250.0 + 200.0)


def test_learners_one_after_the_other_add_their_walls_and_compiles():
    t = timings([A, B], at_once=1)  # one core: A, then B
    assert t["wall_s"] == 50.0 and t["compile_s"] == 7.0
    assert t["env_steps_per_s"] == pytest.approx(10000 / (6000 / 250 + 4000 / 200))  # 10,000 steps in 24 + 20 s


def test_a_third_learner_starts_where_the_first_one_ends():
    t = timings([A, B, C], at_once=2)  # lanes: A (30 s); B then C (20 + 15 s)
    assert t["wall_s"] == 35.0 and t["compile_s"] == 3.0 + 2.0
    assert t["env_steps_per_s"] == pytest.approx(250.0 + 7000 / (4000 / 200 + 3000 / 150))  # 250 + 175


def test_a_shard_without_a_rate_or_compile_is_left_out_of_them():
    t = timings([A, {**B, "compile_s": None, "env_steps_per_s": None}], at_once=1)
    assert t["wall_s"] == 50.0 and t["compile_s"] == 4.0 and t["env_steps_per_s"] == pytest.approx(250.0)
    t = timings([{**A, "compile_s": None, "env_steps_per_s": None}], at_once=1)
    assert t == {"wall_s": 30.0, "compile_s": None, "env_steps_per_s": None}


def _shard_summary(timing: dict, agents: int) -> dict:
    return {
        **timing,
        "varied": [],
        "peak_training_agents": agents,
        "env_workers": 1,
        "cores": {"loop": 0},
        "devices": {"kind": "cpu", "count": 1},
        "agents": [{"agent": j, "seed": j} for j in range(agents)],
    }


@pytest.mark.parametrize(
    "placement, wall, compile_s, rate",
    [
        ({"learners": 2, "chunk_widths": [2, 1], "at_once": 2}, 30.0, 4.0, 450.0),  # two cores
        ({"learners": 2, "chunk_widths": [2, 1], "at_once": 1}, 50.0, 7.0, 10000 / 44),  # one core
        (None, 30.0, 4.0, 450.0),  # a study of --shards: side by side
    ],
    ids=["side-by-side", "one-core", "shards"],
)
def test_the_merged_summary_has_the_runs_timings_and_keeps_each_shards(tmp_path, placement, wall, compile_s, rate):
    study = Study(tmp_path, Config(), ((0, 1), (2,)))
    layout = {"shards": 2, "agents": [[0, 1], [2]], **({"placement": placement} if placement else {})}
    (tmp_path / STUDY_FILE).write_text(json.dumps(layout))
    merged = merged_summary(study, [_shard_summary(A, 2), _shard_summary(B, 1)])
    assert (merged["wall_s"], merged["compile_s"]) == (wall, compile_s)
    assert merged["env_steps_per_s"] == pytest.approx(rate)
    assert merged["env_steps"] == 10000 and merged["peak_training_agents"] == 3 and merged["env_workers"] == 2
    assert [a["agent"] for a in merged["agents"]] == [0, 1, 2] and merged.get("placement") == placement
    assert [(s["wall_s"], s["compile_s"], s["env_steps_per_s"]) for s in merged["shards"]] == [
        (30.0, 4.0, 250.0),
        (20.0, 3.0, 200.0),
    ]


@pytest.mark.parametrize("same", [True, False], ids=["same-choice", "choices-differ"])
def test_the_shards_env_worker_choices_are_kept_each_and_in_the_plan_where_all_agree(tmp_path, same):
    study = Study(tmp_path, Config(), ((0, 1), (2,)))
    plan = {"learners": 2, "chunk_widths": [2, 1], "at_once": 2}
    (tmp_path / STUDY_FILE).write_text(json.dumps({"shards": 2, "agents": [[0, 1], [2]], "placement": plan}))
    on = {"on": True, "by": "the rule", "why": "w"}
    off = on if same else {"on": False, "by": "the rule", "why": "one core"}
    shards = [
        {**_shard_summary(A, 2), "placement": {"env_worker": on}},
        {**_shard_summary(B, 1), "placement": {"env_worker": off}},
    ]
    merged = merged_summary(study, shards)
    assert [s["placement"] for s in merged["shards"]] == [{"env_worker": on}, {"env_worker": off}]
    assert merged["placement"] == ({**plan, "env_worker": on} if same else plan)
