"""The Ray launcher's wait (study/on_ray.py `_wait`) against a fake Ray whose tasks end at once as
each test says: a shard that finishes, one whose worker dies and is retried, one that a signal on
its node stops (retried), one that fails (not retried), retries running out. Without Ray and
without processes; test_ray_shards.py runs the real thing (slow)."""

import pytest

from jaxlander.config import Config
from jaxlander.errors import ShardFailed, ShardInterrupted, StudyFailed
from jaxlander.runtime.shards import Study
from jaxlander.study import on_ray
from jaxlander.study.options import Launch


class FakeRay:
    """ray.wait, ray.get and ray.cancel over tasks that are done when submitted: `ends[i]` lists
    how shard i's attempts end, in order (None: it finished; else what ray.get raises)."""

    class exceptions:
        class RayError(Exception):
            pass

        class RayTaskError(RayError):
            def __init__(self, cause):
                super().__init__(str(cause))
                self.cause = cause

        class WorkerCrashedError(RayError):
            pass

        class TaskUnschedulableError(RayError):
            pass

        class RuntimeEnvSetupError(RayError):
            pass

    def __init__(self, ends: dict):
        self.ends, self.submitted = {i: list(e) for i, e in ends.items()}, []

    def submit(self, i: int):
        self.submitted.append(i)
        return (i, len(self.submitted), self.ends[i].pop(0))

    def wait(self, refs, num_returns, timeout, fetch_local):
        return list(refs), []

    def get(self, ref):
        if ref[2] is not None:
            raise ref[2]

    def cancel(self, ref, force=False):
        raise AssertionError("no stop signal came: nothing is cancelled")


def _wait(tmp_path, ends: dict, retries: int = 3):
    ray = FakeRay(ends)
    study = Study(tmp_path, Config(), tuple((i,) for i in range(len(ends))))
    on_ray._wait(ray, study, sorted(ends), Launch("ray", retries=retries), ray.submit)
    return ray


def test_finished_and_died_shards_are_waited_for_and_the_dead_restarted(tmp_path, capsys):
    died = FakeRay.exceptions.WorkerCrashedError("the worker died")
    stopped = FakeRay.exceptions.RayTaskError(ShardInterrupted("stopped by signal 15 (exit 143)"))
    ray = _wait(tmp_path, {0: [None], 1: [died, None], 2: [stopped, None]})
    assert ray.submitted == [0, 1, 2, 1, 2]
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(" (")[0] for line in lines] == [
        "jaxlander: shard 0/3 finished",
        "jaxlander: shard 1/3 died",
        "jaxlander: shard 2/3 died",
        "jaxlander: shard 1/3 finished",
        "jaxlander: shard 2/3 finished",
    ]
    assert "WorkerCrashedError: the worker died); restarting it from its newest checkpoint (retry 1 of 3)" in lines[1]
    assert "stopped by signal 15 (exit 143)); restarting it" in lines[2]


def test_a_failed_shard_is_not_retried_and_the_study_fails_naming_it(tmp_path, capsys):
    failed = FakeRay.exceptions.RayTaskError(ShardFailed("shards/1 failed with exit code 1: env error"))
    with pytest.raises(StudyFailed, match="shard 1 failed; the others are kept"):
        _wait(tmp_path, {0: [None], 1: [failed]})
    assert "jaxlander: shard 1/2 failed: shards/1 failed with exit code 1: env error" in capsys.readouterr().out
    unschedulable = FakeRay.exceptions.TaskUnschedulableError("no node has 64 CPUs")
    with pytest.raises(StudyFailed, match="shard 0 failed"):
        _wait(tmp_path, {0: [unschedulable]})
    assert "shard 0/1 failed: no node has 64 CPUs" in capsys.readouterr().out


def test_a_shard_that_dies_past_the_retries_fails(tmp_path, capsys):
    died = FakeRay.exceptions.WorkerCrashedError("its node was lost")
    with pytest.raises(StudyFailed, match="shard 0 failed"):
        _wait(tmp_path, {0: [died, died, died]}, retries=1)
    out = capsys.readouterr().out.splitlines()
    assert [line.split(" (")[0].split(":")[1] for line in out] == [" shard 0/1 died", " shard 0/1 failed"]
    assert "(retry 1 of 1)" in out[0] and out[1].endswith("failed: WorkerCrashedError: its node was lost")
    ray = _wait(tmp_path, {0: [died, died, None]}, retries=2)
    assert ray.submitted == [0, 0, 0]
