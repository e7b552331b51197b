"""A study as a library call: `run` starts one, `resume` continues it, each returning the merged
summary once every shard is done.

A study (runtime/shards.py) is N independent populations, each its own run directory
OUT/shards/<i>/. The launchers only decide where the shards run and restart the ones that die:
`local` (study/local.py: processes on the launcher's machine) or `ray` (study/on_ray.py: one Ray task per
shard). One launcher per study: the study directory's lock (runtime/rundir.py) is held while it
waits. When every shard is done, merged.py writes OUT's merged logs and summary.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from jaxlander.config import Config, Execution, check_run
from jaxlander.errors import AlreadyFinished, UsageError
from jaxlander.runtime import rundir
from jaxlander.runtime.shards import Study, create, open_study, split
from jaxlander.study import local, on_ray
from jaxlander.study.merged import merge
from jaxlander.study.options import Launch
from jaxlander.system import cores


def run(
    config: Config,
    shards: int,
    out=None,
    launcher: str = "local",
    execution: Execution = Execution(),
    placement: dict | None = None,
    **launch,
) -> dict:
    """Train every agent of `config` as `shards` shards in `out` (default runs/<time>), run by
    `launcher` ("local" or "ray"; `launch`: study.options.Launch's other fields: ray_address,
    cpus_per_shard, gpus_per_shard, retries), and merge them; returns the merged summary (what
    OUT/summary.json holds). placement: a learner plan (system/learners.py) for summary.json, where
    the study is one run cut into learners (study/learners.py).
    Raises StudyFailed (a shard failed; the others are kept), StudyInterrupted (a stop signal; every
    shard checkpointed: `resume(out)` continues), ConfigError/UsageError before anything is written."""
    how = _check(Launch(launcher, **launch), execution)
    check_run(config, execution)  # the shards check it again, each with its own run directory's layout
    split(config, shards)  # a bad count: one line before anything is written
    out = Path(out or os.path.join("runs", time.strftime("%Y%m%d-%H%M%S")))
    rundir.check_creatable(out)
    return _launch_all(create(out, config, shards, fresh=True, placement=placement), how, execution)


def resume(out, launcher: str = "local", execution: Execution = Execution(), check=None, **launch) -> dict:
    """Continue the study in `out`: run its unfinished shards (each from its newest checkpoint) and
    merge. check(saved_config): raise there to refuse a resume with other settings. Raises
    AlreadyFinished for a merged study, and run's exceptions."""
    how = _check(Launch(launcher, **launch), execution)
    study = open_study(out)
    if check is not None:
        check(study.config)
    if (study.out / "summary.json").exists():
        raise AlreadyFinished(f"{study.out} has already finished (every shard done, merged); nothing to resume")
    return _launch_all(study, how, execution)


def _check(launch: Launch, execution: Execution) -> Launch:
    if launch.launcher == "ray":
        on_ray.import_ray()  # without the extra: one line now, before anything is written
    if execution.track:
        raise UsageError("--track is not supported for a sharded study yet; track a shard's run directory")
    return launch


def _launch_all(study: Study, launch: Launch, execution: Execution) -> dict:
    cores.release(cores.held())  # the CLI's early claim: this process only waits, the shards take the cores
    with rundir.run_lock(study.out):  # one launcher per study: a second one (say a second resume) stops here
        todo = study.unfinished()
        if todo:
            (on_ray.launch if launch.launcher == "ray" else local.launch)(study, todo, launch, execution)
        return merge(study.out)
