"""Trackers are sinks of the CSV rows: TensorBoard's points are episodes.csv's and metrics.csv's,
also across a resume from a middle checkpoint (purge_step drops the points after it); W&B offline
writes its run directory; without the extra, --track is one line naming it."""

import csv
import json
import sys

import pytest

from jaxlander import checkpoint, cli, tracking
from jaxlander.train import resume, train
from support import pinned_config
from test_resume import rewind

CFG = pinned_config(seeds=(0, 1), total_steps=2_000, learning_starts=200, log_every=500, checkpoint_every=800,
                    keep_checkpoints=5)


def _events(run_dir) -> dict:
    """{(agent dir, tag): [(step, value), ...]} read back with tensorboard's EventAccumulator."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = {}
    for d in sorted((run_dir / "tb").iterdir()):
        acc = EventAccumulator(str(d))
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            out[d.name, tag] = [(e.step, e.value) for e in acc.Scalars(tag)]
    return out


def _csv_series(run_dir, table: str, column: str) -> dict:
    rows = list(csv.DictReader(open(run_dir / f"{table}.csv")))
    out = {}
    for r in rows:
        out.setdefault(f"agent{r['agent']}-seed{r['seed']}", []).append((int(r["env_steps"]), float(r[column])))
    return out


def _assert_matches_csv(run_dir):
    events = _events(run_dir)
    for table, column, tol in (("episodes", "return", 1e-3), ("episodes", "length", 0), ("metrics", "loss", 1e-5)):
        for agent, want in _csv_series(run_dir, table, column).items():
            got = events[agent, f"{table}/{column}"]
            assert [s for s, _ in got] == [s for s, _ in want], (agent, table)
            assert [v for _, v in got] == pytest.approx([v for _, v in want], rel=tol, abs=tol)


@pytest.mark.slow  # two trainings with their compiles: ~20 s on a shared core
def test_tensorboard_points_are_the_csv_rows_across_a_resume(tmp_path):
    pytest.importorskip("tensorboardX")
    pytest.importorskip("tensorboard")
    run = tmp_path / "run"
    train(CFG, out=run, track=tracking.Tracking(("tensorboard",)))
    _assert_matches_csv(run)
    steps = sorted(int(p.name.split("-")[1]) for p in checkpoint.checkpoints(run))
    rewind(run, tmp_path / "again", keep_step=steps[0])  # later points stay in the event files, as after a kill
    resume(tmp_path / "again")  # tracking.json: it tracks again without being asked
    _assert_matches_csv(tmp_path / "again")
    timeless = lambda ev: {k: v for k, v in ev.items() if not k[1].endswith(("wall_s", "env_steps_per_s"))}
    assert timeless(_events(tmp_path / "again")) == timeless(_events(run))


def test_wandb_offline_writes_its_run_directory(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    run = tmp_path / "run"
    train(pinned_config(total_steps=600, learning_starts=200, log_every=200), out=run,
          track=tracking.Tracking(("wandb",), wandb_project="jaxlander-test"))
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
