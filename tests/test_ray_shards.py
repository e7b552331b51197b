"""`--launcher ray` on a Ray cluster of two nodes of one CPU each (ray.cluster_utils.Cluster, plus
a head without CPUs that runs no shard): the merged study equals one population; a shard whose
node is removed while it trains, and one whose worker is stopped by SIGSTOP (the watchdog kills
it), is retried, resumes from its checkpoint, and the study still equals the uninterrupted one;
the tasks of a driver killed with SIGKILL are ended by Ray, and a resume finishes the study.
Skipped only where the `[ray]` extra is not installed."""

import os
import signal
import time

import pytest
from study_support import (  # noqa: F401
    STUDY,
    assert_same_results,
    reference,
    run_cli,
    start_cli,
    stop_shard_while_it_trains,
)

from jaxlander.runtime import checkpoint, heartbeat, shards

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster():
    from ray.cluster_utils import Cluster

    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    for _ in range(2):
        c.add_node(num_cpus=1)
    c.wait_for_nodes()
    yield c
    c.shutdown()


def ray_args(cluster, out):
    return [
        "train",
        *STUDY,
        "--shards",
        "2",
        "--launcher",
        "ray",
        "--ray-address",
        cluster.address,
        "--cpus-per-shard",
        "1",
        "--out",
        out,
    ]


def test_ray_shards_equal_one_population(cluster, reference, tmp_path):
    out, log = tmp_path / "study", tmp_path / "driver.log"
    proc = start_cli(*ray_args(cluster, out), log=log)
    assert proc.wait(timeout=600) == 0, log.read_text()[-5000:]
    assert "looks node-local (it is under /tmp)" in log.read_text()  # pytest's tmp_path is on this machine only
    assert_same_results(out, reference)
    study = shards.open_study(out)
    assert all(len(shards.attempts(study, i)) == 1 and shards.attempts(study, i)[0]["node"] for i in range(2))


def test_a_shard_whose_node_is_removed_resumes_on_the_other_node(cluster, reference, tmp_path):
    out, log = tmp_path / "study", tmp_path / "driver.log"
    proc = start_cli(*ray_args(cluster, out), log=log)
    shard_dir, t = out / "shards" / "1", time.time()
    while not (out.is_dir() and checkpoint.checkpoints(shard_dir)):  # shard 1 trains and has checkpointed
        assert proc.poll() is None, log.read_text()
        assert time.time() - t < 600, "shard 1 made no checkpoint"
        time.sleep(0.005)
    first = shards.attempts(shards.open_study(out), 1)[0]
    node = next(n for n in cluster.worker_nodes if n.node_id == first["node"])
    seen = checkpoint.checkpoints(shard_dir)[0].name
    cluster.remove_node(node, allow_graceful=False)
    try:
        os.kill(first["pid"], signal.SIGKILL)  # a lost machine takes its processes with it
    except ProcessLookupError:
        pass
    assert not (shard_dir / "summary.json").exists(), "shard 1 finished before its node was removed"
    assert proc.wait(timeout=600) == 0, log.read_text()
    tries = shards.attempts(shards.open_study(out), 1)
    assert len(tries) >= 2 and tries[-1]["node"] != first["node"]
    assert tries[-1]["resumes_from"] is not None and tries[-1]["resumes_from"] >= seen
    assert_same_results(out, reference)
    cluster.add_node(num_cpus=1)


def test_a_stopped_worker_is_killed_by_the_watchdog_and_its_shard_resubmitted(cluster, reference, tmp_path):
    out, log = tmp_path / "study", tmp_path / "driver.log"
    proc = start_cli(*ray_args(cluster, out), "--stall-timeout", "8", "--compile-timeout", "60", log=log)
    stopped = stop_shard_while_it_trains(out, 1, proc, log)
    assert proc.wait(timeout=600) == 0, log.read_text()[-5000:]
    (line,) = [x for x in log.read_text().splitlines() if x.startswith("jaxlander: shard 1/2 stalled")]
    assert f"pid {stopped['pid']} on node " in line and "(Ray task " in line, line
    assert "it was stopped (SIGSTOP" in line and "(retry 1 of 3)" in line, line
    tries = shards.attempts(shards.open_study(out), 1)
    assert len(tries) == 2 and tries[0]["pid"] == stopped["pid"] and tries[1]["resumes_from"] is not None
    assert_same_results(out, reference)


def test_sigusr2_to_the_driver_stops_the_tasks_and_resume_finishes_the_study(cluster, reference, tmp_path):
    out, log = tmp_path / "study", tmp_path / "driver.log"
    proc = start_cli(*ray_args(cluster, out), log=log)
    t = time.time()
    while not all(checkpoint.checkpoints(out / "shards" / str(i)) for i in range(2)):
        assert proc.poll() is None, log.read_text()
        assert time.time() - t < 600, "no checkpoints"
        time.sleep(0.01)
    proc.send_signal(signal.SIGUSR2)
    assert proc.wait(timeout=300) == 128 + signal.SIGUSR2, log.read_text()
    assert "interrupted by SIGUSR2" in log.read_text() and f"--resume {out}" in log.read_text()
    stopped = [i for i in range(2) if not (out / "shards" / str(i) / "summary.json").exists()]
    assert stopped, "both shards finished before the signal"
    p = run_cli(
        "train", "--resume", out, "--launcher", "ray", "--ray-address", cluster.address, "--cpus-per-shard", "1"
    )
    assert p.returncode == 0, p.stdout + p.stderr
    for i in stopped:  # continued from a checkpoint, not started again
        assert shards.attempts(shards.open_study(out), i)[-1]["resumes_from"] is not None
    assert_same_results(out, reference)


def test_shard_tasks_whose_driver_is_killed_are_ended_by_ray_and_resume_finishes_the_study(
    cluster, reference, tmp_path
):
    # kill -9 of the driver alone: Ray sees its job end and kills the job's workers, so no shard
    # goes on training in the study; a resume on the same cluster continues each from its checkpoint.
    out, log = tmp_path / "study", tmp_path / "driver.log"
    proc = start_cli(*ray_args(cluster, out), log=log)
    t, beats = time.time(), {}
    while len(beats) < 2:  # both shards train and have checkpointed
        assert proc.poll() is None, log.read_text()
        assert time.time() - t < 600, "no checkpoints"
        for i in range(2):
            beat = heartbeat.read(out / "shards" / str(i)) if out.is_dir() else None
            if beat and beat["phase"] == "training" and checkpoint.checkpoints(out / "shards" / str(i)):
                beats[i] = beat
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    t = time.monotonic()
    while any(_alive(b["pid"]) for b in beats.values()):  # the nodes are processes of this machine
        assert time.monotonic() - t < 120, f"Ray left the shard tasks running: {beats}"
        time.sleep(0.1)
    stopped = [i for i in range(2) if not (out / "shards" / str(i) / "summary.json").exists()]
    assert stopped, "both shards finished before Ray ended them"
    p = run_cli(
        "train", "--resume", out, "--launcher", "ray", "--ray-address", cluster.address, "--cpus-per-shard", "1"
    )
    assert p.returncode == 0, p.stdout + p.stderr
    for i in stopped:
        assert shards.attempts(shards.open_study(out), i)[-1]["resumes_from"] is not None
    assert_same_results(out, reference)


def _alive(pid: int) -> bool:
    try:
        state = open(f"/proc/{pid}/stat").read().rpartition(")")[2].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def test_ray_tasks_import_a_users_algorithm_module_from_config_json(cluster, tmp_path):
    """`--import MODULE` with `--launcher ray` and a relative --out: each shard task, a Ray worker
    process, knows the algo only by importing the module that config.json names, and finds the
    study by its path made absolute (a worker's working directory is not the driver's)."""
    import json
    import subprocess
    import sys

    from test_new_algorithm import MODULE, RUN, env, fresh

    cwd = fresh(tmp_path)
    args = [a if a != "1500" else "500" for a in RUN if a not in ("--checkpoint-every", "250")]
    ray = ["--shards", "2", "--launcher", "ray", "--ray-address", cluster.address, "--cpus-per-shard", "1"]
    cmd = [sys.executable, "-m", "jaxlander.cli", "train", *args, *ray, "--out", "runs/r"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=cwd, env=env())
    assert proc.returncode == 0, (proc.stdout[-3000:], proc.stderr[-3000:])
    shards = sorted((cwd / "runs/r/shards").glob("*/summary.json"))
    assert len(shards) == 2
    config = json.loads((cwd / "runs/r/config.json").read_text())
    assert (config["algo"], config["imports"]) == ("munchausen", [MODULE])
