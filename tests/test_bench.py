"""`jaxlander bench` (api/bench.py, api/ceilings.py, cli/bench.py): the ceilings and fractions from
hand-computed rates, the record's shape and its tables, bad flags in one line, and (slow) a
stub-sized real run whose JSON has the same shape. No timing is asserted."""

import dataclasses
import json
import math
import os
import subprocess
import sys

import pytest

from jaxlander import cli
from jaxlander.api import bench
from jaxlander.api.ceilings import SETTINGS, ceilings, setting_result
from jaxlander.cli.bench import sizes_of
from jaxlander.cli.parser import build_parser

SETTING_KEYS = {"setting", "config", "end_to_end_placement", "runs", "median", "end_to_end_fraction"}
MEDIAN_KEYS = {
    "env_only",
    "learner_grad_steps_per_s",
    "act_calls_per_s",
    "device_only",
    "end_to_end",
    "end_to_end_one_core",
    "device_ceiling",
    "serial_ceiling",
    "overlapped_ceiling",
}
FRACTION_KEYS = {"device_only", "end_to_end_one_core", "end_to_end"}
RUN_KEYS = {"agents", "learners", "env_steps_per_s", "wall_s", "compile_s", "over_one_agent", "of_linear"}


def test_ceilings_by_hand():
    # 1 env step at 100/s (10 ms), 1 gradient step at 50/s (20 ms), an act call at 1000/s (1 ms).
    c = ceilings(env=100.0, learner=50.0, act=1000.0, n=1, u=1)
    assert c["device"] == pytest.approx(1 / 0.021)
    assert c["serial"] == pytest.approx(1 / 0.031)
    assert c["overlapped"] == pytest.approx(1 / 0.021)  # the device work is the longer side
    # 4 env steps at 100/s (40 ms) hide nothing: the envs are the longer side.
    assert ceilings(100.0, 50.0, 1000.0, n=4, u=1)["overlapped"] == pytest.approx(4 / 0.04)


def _hand_setting():
    dev = [
        {"learner_grad_steps_per_s": x, "act_calls_per_s": 1000.0, "device_env_steps_per_s": d}
        for x, d in ((40.0, 30.0), (50.0, 40.0), (60.0, 99.0))
    ]
    return setting_result(
        SETTINGS["report"](), "report", [90.0, 100.0, 110.0], dev, [20.0, 21.0, 22.0], [15.0, 16.0, 31.0], "worker"
    )


def test_setting_result_medians_and_fractions():
    r = _hand_setting()
    assert set(r) == SETTING_KEYS | {"fraction_of_ceiling"}
    m, f = r["median"], r["fraction_of_ceiling"]
    assert set(m) == MEDIAN_KEYS and set(f) == FRACTION_KEYS
    assert (m["env_only"], m["learner_grad_steps_per_s"], m["device_only"]) == (100.0, 50.0, 40.0)
    assert (m["end_to_end"], m["end_to_end_one_core"]) == (21.0, 16.0)
    assert f["device_only"] == pytest.approx(40.0 * 0.021)
    assert f["end_to_end_one_core"] == pytest.approx(16.0 * 0.031)
    assert f["end_to_end"] == pytest.approx(21.0 * 0.021) == r["end_to_end_fraction"]["overlapped"]


def test_scaling_against_the_one_agent_run():
    runs = [{"agents": 1, "env_steps_per_s": 100.0}, {"agents": 4, "env_steps_per_s": 300.0}]
    one, four = bench.scaling(runs)
    assert (one["over_one_agent"], one["of_linear"]) == (1.0, 1.0)
    assert (four["over_one_agent"], four["of_linear"]) == (3.0, 0.75)


def test_table_shows_every_measurement():
    record = {
        "presets": [_hand_setting()],
        "population": {
            "preset": "report",
            "steps_per_agent": 1000,
            "runs": bench.scaling(
                [
                    {"agents": 1, "learners": 1, "env_steps_per_s": 100.0},
                    {"agents": 8, "learners": 2, "env_steps_per_s": 400.0},
                ]
            ),
        },
        "compile": {"cold_s": 8.0, "cached_s": 1.0, "cached_over_cold": 0.125},
    }
    text = bench.table(record)
    lines = text.splitlines()
    assert lines[0].split()[:2] == ["preset", "env-only"]
    assert lines[1].split() == ["report", "100", "50", "40", "32", "48", "21", "16", "0.44"]
    assert "  report    0.84  0.50  0.44" in lines
    assert lines[-2].split() == ["8", "2", "400", "4.00", "0.50"]
    assert lines[-1] == "compile (report preset): cold 8.00 s, cached 1.00 s (0.12)"


def test_quick_sizes_and_overrides():
    ns = build_parser().parse_args(["bench", "--quick", "--steps", "7"])
    assert sizes_of(ns, bench.QUICK, bench.DEFAULT) == dataclasses.replace(bench.QUICK, steps=7)
    ns = build_parser().parse_args(["bench"])
    assert sizes_of(ns, bench.QUICK, bench.DEFAULT) == bench.DEFAULT
    assert (ns.presets, ns.agents) == (["report", "fast"], [1, 2, 4, 8])


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--agents", "0"], "--agents: expected a positive integer, got '0'"),
        (["--steps", "x"], "--steps: expected a positive integer, got 'x'"),
        (["--presets", "slow"], "invalid choice: 'slow'"),
        (["--bogus"], "unrecognized arguments: --bogus"),
        (["--json", "/no/such/dir/bench.json"], "the directory /no/such/dir does not exist"),
    ],
)
def test_bad_flags_are_one_line_and_exit_2(capsys, argv, says):
    assert cli.main(["bench", *argv]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and says in err and err.startswith("jaxlander: error:")


def _finite_positive(x):
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


@pytest.mark.slow
def test_a_stub_sized_bench_writes_its_json(tmp_path):
    """The real thing at a few hundred steps: every field present, every rate a positive number."""
    out = tmp_path / "bench.json"
    argv = ["bench", "--presets", "report", "--agents", "1", "2", "--steps", "300", "--repeats", "1"]
    argv += ["--calls", "20", "--population-steps", "200", "--compile-steps", "50", "--json", str(out)]
    proc = subprocess.run(
        [sys.executable, "-m", "jaxlander", *argv], capture_output=True, text=True, env=dict(os.environ)
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    record = json.loads(out.read_text())
    assert set(record) == {"machine", "sizes", "presets", "population", "compile", "bench_s"}
    assert record["sizes"] == {"steps": 300, "repeats": 1, "calls": 20, "population_steps": 200, "compile_steps": 50}
    (setting,) = record["presets"]
    assert set(setting) == SETTING_KEYS | {"fraction_of_ceiling"} and setting["setting"] == "report"
    assert set(setting["median"]) == MEDIAN_KEYS and all(map(_finite_positive, setting["median"].values()))
    assert set(setting["fraction_of_ceiling"]) == FRACTION_KEYS
    runs = record["population"]["runs"]
    assert [r["agents"] for r in runs] == [1, 2] and all(set(r) == RUN_KEYS for r in runs)
    assert all(_finite_positive(r["env_steps_per_s"]) and r["learners"] >= 1 for r in runs)
    assert set(record["compile"]) == {"cold_s", "cached_s", "cached_over_cold"}
    assert all(map(_finite_positive, record["compile"].values()))
    assert bench.table(record).splitlines()[1].startswith("report")  # its own tables read it back


def test_a_stub_sized_run_in_process_has_the_record_shape(monkeypatch):
    """bench.run itself at a stub size, in this process: the env-only and device rates measured for
    real (a few calls, a small network and buffer), each fresh-process run (end to end, populations,
    compile) replaced by a stand-in of its return shape, so that the record's assembly is checked in
    seconds."""
    from jaxlander.api import ceilings

    children = []

    def train_child(config, machine, **execution):
        children.append(execution)
        return {"env_steps_per_s": 100.0 + len(children), "compile_s": 2.0 / len(children), "wall_s": 3.0}

    def population_run(agents, steps, machine, out):
        return {"agents": agents, "learners": 1 + (agents > 1), "env_steps_per_s": 90.0 * agents, "wall_s": 1.0}

    monkeypatch.setattr(ceilings, "train_child", train_child)
    monkeypatch.setattr(bench, "train_child", train_child)
    monkeypatch.setattr(bench, "population_run", population_run)
    tiny = SETTINGS["report"]().replace(buffer_size=256, hidden=(8,), batch_size=8)  # a smaller buffer to fill
    monkeypatch.setitem(SETTINGS, "report", lambda: tiny)
    machine = ceilings.Machine(cores=(0,), env_worker=True)
    sizes = bench.Sizes(steps=10, repeats=2, calls=2, population_steps=10, compile_steps=10)
    said = []
    record = bench.run(machine, ["report"], [2, 1], sizes, log=said.append)
    assert set(record) == {"machine", "sizes", "presets", "population", "compile", "bench_s"}
    assert record["machine"]["usable_cores"] == 1 and record["machine"]["cpu"]  # the Machine's cores
    assert record["sizes"] == dataclasses.asdict(sizes)
    (setting,) = record["presets"]
    assert set(setting) == SETTING_KEYS | {"fraction_of_ceiling"} and setting["setting"] == "report"
    assert set(setting["median"]) == MEDIAN_KEYS and all(map(_finite_positive, setting["median"].values()))
    assert set(setting["fraction_of_ceiling"]) == FRACTION_KEYS
    assert [len(setting["runs"][k]) for k in ("env_only", "device", "end_to_end", "end_to_end_one_core")] == [2] * 4
    # end to end alternates the worker and 1 core placements, then compile runs cold and cached on one cache
    assert [c["pin_cpu"] for c in children[:4]] == ["worker", True, "worker", True]
    assert children[4]["compile_cache"] == children[5]["compile_cache"] and len(children) == 6
    assert setting["runs"]["end_to_end"] == [101.0, 103.0] and setting["median"]["end_to_end"] == 102.0
    assert [r["agents"] for r in record["population"]["runs"]] == [1, 2]  # the fewest agents first
    assert record["population"]["runs"][1]["over_one_agent"] == 2.0
    assert record["compile"] == {"cold_s": 2.0 / 5, "cached_s": 2.0 / 6, "cached_over_cold": pytest.approx(5 / 6)}
    assert len(said) == 4 and said[0].startswith("measuring the report preset")
    json.dumps(record)  # what --json writes
    assert bench.table(record).splitlines()[1].startswith("report")
