"""The local launcher: a study's shards as processes on this machine, restarted when they die.

Every shard runs the same way: `jaxlander train --resume OUT --shard i/N`, which starts shard i
or continues it from its newest checkpoint (checkpoints resume bitwise), in one process of its
own, as many at once as the cores allow, each confined to `--cpus-per-shard` cores claimed
through system.cores (so shards, and other jaxlander runs, never share a core); inside them the
one-host placement (system.placement.plan) puts the loop and env workers as it would for a run
alone on those cores.

A shard that dies (killed) is started again, up to `retries` times, and resumes from its newest
checkpoint; one that fails (an env error, bad input) is not, as it would fail again. SIGINT,
SIGTERM and SIGUSR2 (SLURM's preemption warning) sent to the launcher are passed on to its shards,
which checkpoint and exit; `study.resume(OUT)` (`jaxlander train --resume OUT`) continues every
unfinished shard. on_ray.py launches the same shards as Ray tasks.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from jaxlander.config import Execution
from jaxlander.errors import StudyFailed, StudyInterrupted
from jaxlander.runtime import shards
from jaxlander.study.options import Launch
from jaxlander.system import cores


def shard_argv(study: shards.Study, i: int, cpus: int, execution: Execution) -> list:
    """The `jaxlander train` arguments that start or continue shard i in a process of its own."""
    extra = [f for f, on in (("--no-env-worker", not execution.env_worker), ("--no-pin-cpu", not execution.pin_cpu),
                             ("--no-compile-cache", not execution.compile_cache)) if on]
    for name, value in execution.given().items():  # the run-layout flags given, as the CLI spells them
        flag = "--" + name.replace("_", "-")
        extra += [flag if value else f"--no-{flag[2:]}"] if isinstance(value, bool) else [flag, str(value)]
    return ["train", "--resume", str(study.out), "--shard", f"{i}/{study.n}", "--cpus-per-shard", str(cpus),
            "--no-progress", *extra]


def launch(study: shards.Study, todo: list, how: Launch, execution: Execution) -> None:
    """Run the shards in `todo` as processes on this machine (--cpus-per-shard cores each).
    Raises StudyFailed (a shard failed) or StudyInterrupted (a stop signal)."""
    allowed = cores.allowed() or [0]
    cpus = how.cpus_per_shard or max(1, len(allowed) // len(todo))
    run_local(study, todo, cpus, max(1, len(allowed) // cpus), how.retries,
              lambda i: shard_argv(study, i, cpus, execution))


def run_local(study: shards.Study, todo: list, cpus: int, parallel: int, retries: int, argv) -> None:
    """Run shards `todo` as `python -m jaxlander.cli <argv(i)>` processes, `parallel` at once, each
    restarted up to `retries` times if it dies. Raises StudyFailed or StudyInterrupted."""
    pending, running, tries, failed = list(todo), {}, {i: 0 for i in todo}, []

    def forward(signum):
        for p, _ in list(running.values()):
            if p.poll() is None:
                p.send_signal(signum)

    stop = StopSignals(forward)
    print(f"jaxlander: {len(todo)} shard{'s' * (len(todo) != 1)} of {study.out}, {parallel} at once on "
          f"{cpus} core{'s' * (cpus != 1)} each; logs in {study.out / 'launch'}", flush=True)
    with stop:
        while pending or running:
            while pending and len(running) < parallel and stop.signum is None:
                i = pending.pop(0)
                tries[i] += 1
                running[i] = (_start(study, i, argv(i)), time.perf_counter())
            time.sleep(0.2)
            for i, (p, t0) in list(running.items()):
                if p.poll() is None:
                    continue
                del running[i]
                code = p.returncode
                if code == 0:
                    print(f"jaxlander: shard {i}/{study.n} finished in {time.perf_counter() - t0:.1f} s", flush=True)
                elif (code < 0 or code >= 128) and stop.signum is None and tries[i] <= retries:
                    print(f"jaxlander: shard {i}/{study.n} died (exit {code}); restarting it from its newest "
                          f"checkpoint (retry {tries[i]} of {retries})", flush=True)
                    pending.insert(0, i)
                elif stop.signum is None:
                    failed.append(i)
                    print(f"jaxlander: shard {i}/{study.n} failed (exit {code}): {_last_line(study, i)}", flush=True)
    outcome(study, stop.signum, failed, f" (their logs: {study.out / 'launch'})")


def outcome(study: shards.Study, signum, failed: list, where: str = "") -> None:
    """How a launcher's wait ended: StudyInterrupted after a stop signal, StudyFailed if a shard
    failed (naming `where` its logs are), else nothing."""
    if signum is not None:
        raise StudyInterrupted(signum, study.out)
    if failed:
        raise StudyFailed(f"shard{'s' * (len(failed) > 1)} {', '.join(map(str, failed))} failed{where}; "
                          f"the others are kept")


def _start(study: shards.Study, i: int, argv: list) -> subprocess.Popen:
    log = study.out / "launch" / f"{i}.log"
    log.parent.mkdir(exist_ok=True)
    with open(log, "a") as f:  # the child keeps its own descriptor
        return subprocess.Popen([sys.executable, "-m", "jaxlander.cli", *argv], stdout=f, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)


def _last_line(study: shards.Study, i: int) -> str:
    log = study.out / "launch" / f"{i}.log"
    lines = [line for line in log.read_text(errors="replace").splitlines() if line.strip()] if log.exists() else []
    return lines[-1].strip() if lines else f"no output (see {log})"


class StopSignals:
    """While a launcher waits: SIGINT, SIGTERM and SIGUSR2 are recorded in `signum` and handed to
    `forward(signum)` (the local launcher passes them on to its shards); no shard starts after."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR2)

    def __init__(self, forward=None):
        self.forward, self.signum, self.old = forward, None, {}

    def __enter__(self):
        self.old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)

    def _handle(self, signum, frame):
        self.signum = signum
        if self.forward is not None:
            self.forward(signum)


