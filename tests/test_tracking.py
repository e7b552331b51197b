"""Trackers are sinks of the CSV rows: TensorBoard's points are episodes.csv's and metrics.csv's,
also across a resume from a middle checkpoint (purge_step drops the points after it) and after
kill -9 before, inside and after checkpoints (ten times); W&B offline writes its run directory;
without the extra, --track is one line naming it."""

import collections
import csv
import glob
import json
import os
import random
import signal
import subprocess
import sys

import pytest
from support import pinned_config
from test_resume import TESTS, cli_env, newest_step, rewind, wait_for

from jaxlander import cli
from jaxlander.api.training import resume, train
from jaxlander.config import Execution
from jaxlander.runtime import checkpoint, tracked, tracking
from jaxlander.runtime.records import AgentRecord
from jaxlander.runtime.runlog import CsvSink, read_logs

CFG = pinned_config(seeds=(0, 1), total_steps=2_000, learning_starts=200, log_every=500)
CHECKPOINTS = Execution(checkpoint_every=800, keep_checkpoints=5)


def _events(run_dir) -> dict:
    """{(agent dir, tag): [(step, value), ...]} read back with tensorboard's EventAccumulator (every
    point: no reservoir sampling)."""
    from tensorboard.backend.event_processing.event_accumulator import SCALARS, EventAccumulator

    out = {}
    for d in sorted((run_dir / "tb").iterdir()):
        acc = EventAccumulator(str(d), size_guidance={SCALARS: 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            out[d.name, tag] = [(e.step, e.value) for e in acc.Scalars(tag)]
    return out


_TOLERANCE = {".3f": 6e-4, ".5f": 6e-6, ".1f": 0.06}  # half the CSV's last digit


def _tolerance(column: str) -> float:
    from jaxlander.runtime.runlog import _FORMATS

    return _TOLERANCE.get(_FORMATS.get(column), 0.0)


def tracked_minus_logged(run_dir) -> list:
    """What TensorBoard shows that the CSVs do not hold, and the reverse: one line per series that
    differs (none: every row is a point, once, at its env step, with its value)."""
    events, problems, series = _events(run_dir), [], set()
    for table in ("episodes", "metrics", "evals"):
        path = run_dir / f"{table}.csv"
        rows = list(csv.DictReader(open(path))) if path.exists() else []
        by_agent = collections.defaultdict(list)
        for r in rows:
            by_agent[f"agent{r['agent']}-seed{r['seed']}"].append(r)
        for agent, agent_rows in by_agent.items():
            for column in agent_rows[0]:
                if column in ("agent", "seed", "env_steps"):
                    continue
                series.add((agent, f"{table}/{column}"))
                want = [(int(r["env_steps"]), float(r[column])) for r in agent_rows]
                got = events.get((agent, f"{table}/{column}"), [])
                if [s for s, _ in got] != [s for s, _ in want]:
                    missing = collections.Counter(s for s, _ in want) - collections.Counter(s for s, _ in got)
                    twice = collections.Counter(s for s, _ in got) - collections.Counter(s for s, _ in want)
                    problems.append(
                        f"{agent} {table}/{column}: {sum(missing.values())} missing "
                        f"{sorted(missing.elements())[:6]}, {sum(twice.values())} extra "
                        f"{sorted(twice.elements())[:6]} of {len(want)}"
                    )
                elif [v for _, v in got] != pytest.approx([v for _, v in want], rel=1e-5, abs=_tolerance(column)):
                    problems.append(f"{agent} {table}/{column}: values differ")
    problems += [
        f"{agent} {tag}: {len(points)} points, no CSV column"
        for (agent, tag), points in events.items()
        if (agent, tag) not in series
    ]
    return problems


class _StopAgent1:
    """Stops agent 1 at its first metrics row (500 env steps): agent 0 trains on, and agent 1's
    metrics rows repeat that step, before the first checkpoint (800) and after it."""

    def on_log(self, run):
        if run.agents[1].training:
            run.stop_agent(1)


@pytest.mark.slow  # two trainings with their compiles: ~20 s on a shared core
def test_tensorboard_points_are_the_csv_rows_across_a_resume(tmp_path):
    pytest.importorskip("tensorboardX")
    pytest.importorskip("tensorboard")
    run = tmp_path / "run"
    train(
        CFG,
        out=run,
        callbacks=[_StopAgent1()],
        execution=CHECKPOINTS.replace(track=tracking.Tracking(("tensorboard",))),
    )
    assert tracked_minus_logged(run) == []
    assert [s for s, _ in _events(run)["agent1-seed1", "metrics/loss"]] == [500] * 4  # one step, four rows
    steps = sorted(int(p.name.split("-")[1]) for p in checkpoint.checkpoints(run))
    rewind(run, tmp_path / "again", keep_step=steps[0])  # later points stay in the event files, as after a kill
    resume(tmp_path / "again", callbacks=[_StopAgent1()])  # tracking.json: it tracks again without being asked
    assert tracked_minus_logged(tmp_path / "again") == []
    timeless = lambda ev: {k: v for k, v in ev.items() if not k[1].endswith(("wall_s", "env_steps_per_s"))}
    a, b = timeless(_events(tmp_path / "again")), timeless(_events(run))
    assert a.keys() == b.keys()
    for k in a:  # rows written again from the CSVs have their precision
        assert [s for s, _ in a[k]] == [s for s, _ in b[k]], k
        assert [v for _, v in a[k]] == pytest.approx([v for _, v in b[k]], rel=1e-5, abs=_tolerance(k[1].split("/")[1]))


@pytest.mark.slow
def test_wandb_offline_writes_its_run_directory(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    run = tmp_path / "run"
    train(
        pinned_config(total_steps=600, learning_starts=200, log_every=200),
        out=run,
        track=tracking.Tracking(("wandb",), wandb_project="jaxlander-test"),
    )
    saved = json.loads((run / "tracking.json").read_text())
    assert saved["track"] == ["wandb"] and saved["wandb_id"]
    offline = list((run / "wandb").glob(f"offline-run-*-{saved['wandb_id']}"))
    assert offline and list(offline[0].glob("*.wandb"))


def test_track_without_its_extra_is_one_line(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "tensorboardX", None)  # import raises ImportError
    code = cli.main(["train", "--track", "tensorboard", "--out", str(tmp_path / "r"), "--env-id", "CartPole-v1"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "tensorboardX" in err and "jaxlander[track]" in err
    assert not (tmp_path / "r").exists()


# ---- a resume makes the trackers hold the CSVs' rows, once -----------------------------------------


def _episode(agent, step, ret):
    return {
        "agent": agent,
        "seed": agent,
        "episode": 0,
        "env_steps": step,
        "return": ret,
        "length": 9,
        "epsilon": 0.5,
        "wall_s": step / 7,
    }


def _metrics(agent, step, loss):
    return {
        "agent": agent,
        "seed": agent,
        "env_steps": step,
        "grad_steps": step,
        "loss": loss,
        "q_mean": 1.5,
        "epsilon": 0.5,
        "env_steps_per_s": 123.4,
        "wall_s": step / 7,
    }


# Rows up to a checkpoint at env step 40, and after it. Agent 0's two envs end two episodes in one
# vector step (20 and 40); agent 1 stopped at 25 while agent 0 trains, so its metrics rows repeat 25.
BEFORE = [
    ("episodes", _episode(0, s, r)) for s, r in ((10, 1.0), (20, 2.0), (20, 3.0), (30, 4.0), (40, 5.0), (40, 6.0))
]
BEFORE += [
    ("metrics", _metrics(0, 20, 0.1)),
    ("metrics", _metrics(1, 25, 0.2)),
    ("metrics", _metrics(1, 25, 0.2)),
    ("metrics", _metrics(0, 40, 0.3)),
    ("metrics", _metrics(1, 25, 0.2)),
]
AFTER = [("episodes", _episode(0, s, r)) for s, r in ((50, 7.0), (60, 8.0), (60, 9.0))]
AFTER += [("metrics", _metrics(0, 60, 0.4)), ("metrics", _metrics(1, 25, 0.2))]
LOST = (2, 4, 8)  # rows of BEFORE a killed writer had not written: the second at 20, the first at 40, one at 25


def _run_dir(tmp_path):
    """An empty run directory of two agents, and their records."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}\n")
    return run, [AgentRecord(i, i, pinned_config(seeds=(i,))) for i in range(2)]


def _killed_run(run_dir, sinks):
    """The run directory as a kill leaves it: the CSVs hold BEFORE and AFTER (their length at the
    checkpoint returned), the trackers BEFORE but LOST, and AFTER."""
    logs = CsvSink(run_dir)
    for i, (table, row) in enumerate(BEFORE):
        logs.write(table, row)
        for sink in sinks if i not in LOST else ():
            sink.write(table, row)
    offsets = logs.offsets()
    _log_and_close(logs, sinks, AFTER)
    return offsets


def _log_and_close(logs, sinks, rows):
    """Each (table, row) of `rows` to the CSVs and every sink, then all of them closed."""
    for table, row in rows:
        logs.write(table, row)
        for sink in sinks:
            sink.write(table, row)
    for out in (logs, *sinks):
        out.close()


def _resume(run_dir, records, track, offsets):
    """A resume from the checkpoint: the CSVs cut back, the trackers opened, AFTER logged again."""
    logs = CsvSink(run_dir, offsets=offsets)
    _log_and_close(logs, tracking.open_sinks(track, run_dir, records, [], resumed=True), AFTER)


def _tear_newest_event_file(logdir, nbytes):
    newest = sorted(logdir.glob("*tfevents*"))[-1]
    os.truncate(newest, newest.stat().st_size - nbytes)


def test_a_resume_rewrites_what_tensorboard_lacks_and_drops_what_it_holds_twice(tmp_path):
    """Lost points before the checkpoint, extra ones after it, a torn last record, repeated steps,
    and a kill inside the resume's own rewriting: each series ends equal to its CSV rows."""
    pytest.importorskip("tensorboardX")
    pytest.importorskip("tensorboard")
    run, records = _run_dir(tmp_path)
    track = tracking.Tracking(("tensorboard",))
    offsets = _killed_run(run, [tracking.TensorBoardSink(run / "tb", records, [])])
    _tear_newest_event_file(run / "tb" / "agent0-seed0", 3)  # its last point (metrics/wall_s at 60) torn
    shown = tracked.tensorboard_steps(run / "tb" / "agent0-seed0")
    assert shown["episodes/return"] == [10, 20, 30, 40, 50, 60, 60]
    assert shown["metrics/loss"] == [20, 40, 60] and shown["metrics/wall_s"] == [20, 40]
    assert tracked_minus_logged(run)  # as the CSVs will be cut back: points lost before 40, extra after

    _resume(run, records, track, offsets)
    assert tracked_minus_logged(run) == []
    # Killed again while the next resume rewrote agent 1's points: its newest file is cut short.
    _tear_newest_event_file(run / "tb" / "agent1-seed1", 40)
    assert tracked_minus_logged(run)
    _resume(run, records, track, offsets)
    assert tracked_minus_logged(run) == []
    assert len(list((run / "tb" / "agent1-seed1").glob("*tfevents*"))) == 3  # one writer an agent a process


def test_purge_step_is_the_first_step_where_a_series_differs():
    row = lambda step: {"agent": 0, "seed": 0, "env_steps": step, "loss": 0.5}
    rows = {"metrics": [row(10), row(20), row(20), row(30)]}
    assert tracking.purge_step({"metrics/loss": [10, 20, 20, 30]}, rows, []) is None
    assert tracking.purge_step({"metrics/loss": [10, 20, 30]}, rows, []) == 20  # one of two at 20 lost
    assert tracking.purge_step({"metrics/loss": [10, 20, 20, 30, 30, 40]}, rows, []) == 30  # logged after
    assert tracking.purge_step({"metrics/loss": [10, 20, 20, 30, 5]}, rows, []) == 5  # out of order
    assert tracking.purge_step({"metrics/loss": [10, 20, 20, 30], "metrics/q_mean": [7]}, rows, []) == 7
    assert tracking.purge_step({}, rows, []) == 10  # tracking from this resume on: every row again


def test_wandb_offline_resume_logs_each_csv_row_once(tmp_path, monkeypatch):
    """The rows a killed process never handed to W&B are logged by the resume, those it did (the
    checkpoint's and after) are not logged again: W&B's offline directories hold each row once."""
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    run, records = _run_dir(tmp_path)
    sink = tracking.WandbSink(run, tracking.Tracking(("wandb",), wandb_project="jaxlander-test"), records, [])
    track = tracking.Tracking.load(run)  # with the W&B run's id
    _resume(run, records, track, _killed_run(run, [sink]))
    held = collections.Counter((r.label, r.table, r.env_steps) for r in tracked.wandb_rows(run, track.wandb_id))
    want = collections.Counter(
        (f"agent{r['agent']}-seed{r['seed']}", table, r["env_steps"])
        for table, rows in read_logs(run).items()
        for r in rows
    )
    assert held == want and sum(want.values()) == len(BEFORE) + len(AFTER)
    assert len(list((run / "wandb").glob(f"offline-run-*/run-{track.wandb_id}.wandb"))) == 2


# ---- kill -9 at checkpoints ------------------------------------------------------------------------

# Each kill is triggered by the run's own events (tests/faults.py SIGKILLs the process as its n-th
# checkpoint save starts, inside it, or right after its rename), never by the clock. The resume that
# follows is stopped by SIGINT once it has saved a checkpoint of its own (a clean exit that closes
# its event files), and TensorBoard must then hold every row of the CSVs, once. The process killed
# next resumes from there. A killed process commits at most 2 checkpoints of its own and a check
# 2 (its first, then the SIGINT's one step later), so ten rounds end before 1,210 of the 1,400
# --total-steps, at any speed; the last resume runs to the end.
TRACK_EVERY = 40
TRACK_RUN = [
    "--env-id",
    "CartPole-v1",
    "--preset",
    "report",
    "--buffer-size",
    "5000",
    "--hidden",
    "32",
    "32",
    "--seeds",
    "0",
    "1",
    "--learning-starts",
    "200",
    "--total-steps",
    "1400",
    "--checkpoint-every",
    str(TRACK_EVERY),
    "--log-every",
    "20",
    "--eval-every",
    "300",
    "--eval-during-episodes",
    "2",
    "--eval-episodes",
    "2",
    "--no-stop-when-solved",
    "--no-progress",
    "--track",
    "tensorboard",
]
KILLS = ("kill-before-save", "kill-in-save", "kill-after-save")


def start_cli(log, args, cache, fault: str | None = None):
    """The CLI with `args`, its output in `log`; with `fault` ("kill-...=n"), run by tests/faults.py.
    Its compiled programs are cached in `cache` (every process of a test compiles the same ones)."""
    env = dict(
        cli_env(),
        JAX_COMPILATION_CACHE_DIR=str(cache),
        JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
        JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0",
    )
    # An in-process W&B test leaves this session's W&B service in WANDB_SERVICE: a child would share it, and a
    # killed child's run would stay "in use" there for good. Each process gets its own, as a user's does.
    env.pop("WANDB_SERVICE", None)
    head = [str(TESTS / "faults.py"), fault] if fault else ["-m", "jaxlander.cli"]
    with open(log, "w") as f:
        return subprocess.Popen(
            [sys.executable, *head, *map(str, args)], stdout=f, stderr=subprocess.STDOUT, text=True, env=env
        )


def track_kill_plan(rng: random.Random) -> list:
    """Ten kills, each kind at least three times, in a seeded order: (fault, n). Before and inside a
    save, n >= 2, so the process has committed a checkpoint of its own first."""
    kinds = list(KILLS) * 3 + [rng.choice(KILLS)]
    rng.shuffle(kinds)
    return [(k, rng.choice([1, 2]) if k == "kill-after-save" else rng.choice([2, 3])) for k in kinds]


@pytest.mark.slow  # 21 processes, compiled once: ~2.5 min on a 2-core machine
def test_tensorboard_holds_every_csv_row_once_after_kill_9_ten_times(tmp_path):
    pytest.importorskip("tensorboardX")
    pytest.importorskip("tensorboard")
    run, cache, seen = tmp_path / "run", tmp_path / "jax-cache", []
    args = ["train", *TRACK_RUN, "--out", run]
    plan = track_kill_plan(random.Random(0))
    for i, (fault, n) in enumerate(plan):
        log, resumed_from = tmp_path / f"kill-{i}.log", newest_step(run)
        proc = start_cli(log, args, cache, fault=f"{fault}={n}")
        proc.wait(timeout=300)
        assert proc.returncode == -signal.SIGKILL, log.read_text()
        half_written = glob.glob(str(run / "checkpoints" / ".tmp-*"))
        assert bool(half_written) == (fault == "kill-in-save"), (i, fault, half_written)
        killed_at = newest_step(run)
        assert killed_at > resumed_from, f"kill {i}: no progress"
        args = ["train", "--resume", run, "--no-progress"]
        log = tmp_path / f"resume-{i}.log"
        proc = start_cli(log, args, cache)
        last = i == len(plan) - 1
        if not last and wait_for(lambda: newest_step(run) > killed_at, proc, "a checkpoint after the resume"):
            proc.send_signal(signal.SIGINT)  # saves a checkpoint and exits 130, its event files closed
        proc.wait(timeout=300)
        assert proc.returncode == (0 if last else 130), log.read_text()
        problems = tracked_minus_logged(run)
        seen.append(f"{fault}={n} {resumed_from}->{killed_at}->{newest_step(run)}")
        assert not problems, f"after kill {i} ({seen[-1]}):\n" + "\n".join(problems)
    print("kills:", "; ".join(seen))
    assert (run / "summary.json").exists()
    for d in (run / "tb").iterdir():
        steps = [s for s, _ in _events(run)[d.name, "episodes/return"]]
        assert steps == sorted(set(steps))  # one env per agent: one episode per step at most


def _with(args: list, **flags) -> list:
    """`args` with the value of each `--flag` in `flags` (underscores for dashes) replaced."""
    out = list(args)
    for name, value in flags.items():
        i = out.index("--" + name.replace("_", "-"))
        out[i + 1 : i + 2] = [str(value)] if not isinstance(value, list) else value
    return out


# Columns a resumed run logs again with the same values (not the clock's).
_REPEATED = ("episode", "return", "length", "epsilon", "grad_steps", "loss", "q_mean", "eval_mean", "eval_std")


@pytest.mark.slow  # three processes, each starting W&B: ~45 s of CPU (1.5-3 min here, shared)
def test_wandb_offline_holds_every_csv_row_once_after_kill_9(tmp_path, monkeypatch):
    """Killed after a checkpoint and before one, resumed each time: W&B's offline directories
    together hold each CSV row once, at its env step, with its values (the clock's aside)."""
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    run, cache = tmp_path / "run", tmp_path / "jax-cache"
    args = [
        "train",
        *_with(TRACK_RUN, total_steps=600, track=["wandb", "--wandb-project", "jaxlander-test"]),
        "--out",
        run,
    ]
    for i, (fault, n) in enumerate((("kill-after-save", 2), ("kill-before-save", 2))):
        proc = start_cli(tmp_path / f"kill-{i}.log", args, cache, fault=f"{fault}={n}")
        proc.wait(timeout=300)
        assert proc.returncode == -signal.SIGKILL, (tmp_path / f"kill-{i}.log").read_text()
        args = ["train", "--resume", run, "--no-progress"]
    proc = start_cli(tmp_path / "last.log", args, cache)
    assert proc.wait(timeout=300) == 0, (tmp_path / "last.log").read_text()
    run_id = json.loads((run / "tracking.json").read_text())["wandb_id"]
    assert len(list((run / "wandb").glob(f"offline-run-*/run-{run_id}.wandb"))) == 3
    got = collections.defaultdict(list)
    for r in tracked.wandb_rows(run, run_id):
        got[r.label, r.table].append((r.env_steps, *(r.values.get(c) for c in _REPEATED)))
    want = collections.defaultdict(list)
    for table, rows in read_logs(run).items():
        for r in rows:
            want[f"agent{r['agent']}-seed{r['seed']}", table].append((r["env_steps"], *(r.get(c) for c in _REPEATED)))
    assert set(got) == set(want)
    for key in want:
        assert sorted(s for s, *_ in got[key]) == sorted(s for s, *_ in want[key]), key  # each row once
        for (_, *a), (_, *b) in zip(sorted(got[key]), sorted(want[key])):
            assert [x for x in a if x is not None] == pytest.approx(
                [x for x in b if x is not None], rel=1e-5, abs=6e-4
            ), key
