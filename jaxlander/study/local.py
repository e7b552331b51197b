"""The local launcher: a study's shards as processes on the launcher's machine, restarted when they die.

Each shard runs as `jaxlander train --resume OUT --shard i/N`, which starts shard i or continues
it from its newest checkpoint, in a process of its own, as many at once as the cores allow, each
confined to `--cpus-per-shard` cores claimed through system.cores (so no two share a core), with
the one-host placement (system.placement.plan) inside them.

A shard that dies is started again, up to `retries` times, from its newest checkpoint; one that
fails (an env error, bad input) is not. A shard that stalls (study/watchdog.py) is asked for its
stacks, killed, and restarted as one that died. The stop signals (SIGINT, SIGTERM, SIGUSR2, and
SIGHUP unless ignored) to the launcher are passed on to its shards, which checkpoint and exit; each
shard follows the launcher (system/lifeline.py), so one killed outright leaves none running.
`study.resume(OUT)` continues every unfinished shard, after waiting for any shard an earlier
launcher left still stopping (study/leftovers.py). on_ray.py launches the same shards as Ray tasks."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time

from jaxlander.config import Execution
from jaxlander.errors import StudyFailed, StudyInterrupted
from jaxlander.runtime import heartbeat, shards
from jaxlander.study import leftovers
from jaxlander.study.options import Launch
from jaxlander.study.watchdog import Stall, Watch, dump_and_kill
from jaxlander.system import cores
from jaxlander.system.lifeline import child_env, stop_signals

PROGRESS_EVERY_S = 10.0  # a run cut into learners prints their progress this often (one line each time)
KILL_WAIT_S = 30.0  # the longest wait for a killed process to be gone before its shard is retried


def shard_argv(study: shards.Study, i: int, cpus: int, execution: Execution) -> list:
    """The `jaxlander train` arguments that start or continue shard i in a process of its own."""
    extra = [
        f
        for f, on in (
            ("--env-worker", execution.env_worker is True),
            ("--no-env-worker", execution.env_worker is False),
            ("--no-pin-cpu", not execution.pin_cpu),
            ("--no-compile-cache", not execution.compile_cache),
        )
        if on
    ]
    for name, value in execution.given().items():  # the run-layout flags given, as the CLI spells them
        flag = "--" + name.replace("_", "-")
        extra += [flag if value else f"--no-{flag[2:]}"] if isinstance(value, bool) else [flag, str(value)]
    return [
        "train",
        "--resume",
        str(study.out),
        "--shard",
        f"{i}/{study.n}",
        "--cpus-per-shard",
        str(cpus),
        "--no-progress",
        *extra,
    ]


def launch(study: shards.Study, todo: list, how: Launch, execution: Execution) -> None:
    """Run the shards in `todo` as processes on the local machine (--cpus-per-shard cores each).
    Raises StudyFailed (a shard failed, or died or stalled past the retries) or StudyInterrupted
    (a stop signal)."""
    allowed = cores.allowed() or [0]
    at_most = (shards.placement(study) or {}).get("at_most")  # programs one after another (system/learners.py)
    cpus = how.cpus_per_shard or max(1, len(allowed) // min(len(todo), at_most or len(todo)))
    parallel = min(max(1, len(allowed) // cpus), at_most or len(allowed))
    noun = "learner" if shards.placement(study) else "shard"
    for i in todo:  # an earlier launcher's shard still stopping (study/leftovers.py): waited for
        leftovers.wait_for(study, i, how, noun)
    run_local(study, todo, cpus, parallel, how, lambda i: shard_argv(study, i, cpus, execution))


def run_local(study: shards.Study, todo: list, cpus: int, parallel: int, how: Launch, argv) -> None:
    """Run shards `todo` as `python -m jaxlander.cli <argv(i)>` processes, `parallel` at once, each
    restarted up to `how.retries` times if it dies or stalls (study/watchdog.py: silent past
    how.stall_timeout, or how.compile_timeout in a compile). Raises StudyFailed or StudyInterrupted."""
    pending, running, tries, failed, stalled = list(todo), {}, {i: 0 for i in todo}, [], set()

    def forward(signum):
        for p, _, _ in list(running.values()):
            if p.poll() is None:
                p.send_signal(signum)

    stop = StopSignals(forward)
    noun = "learner" if shards.placement(study) else "shard"  # one run cut into learners (study/learners.py)
    print(
        f"jaxlander: {len(todo)} {noun}{'s' * (len(todo) != 1)} of {study.out}, {parallel} at once on "
        f"{cpus} core{'s' * (cpus != 1)} each; logs in {study.out / 'launch'}",
        flush=True,
    )
    shown = time.monotonic()
    with stop:
        while pending or running:
            while pending and len(running) < parallel and stop.signum is None:
                i = pending.pop(0)
                tries[i] += 1
                p = _start(study, i, argv(i))
                running[i] = (p, time.perf_counter(), Watch(i, study.shard_dir(i), time.monotonic(), pid=p.pid))
            time.sleep(0.2)
            if noun == "learner" and time.monotonic() >= shown + PROGRESS_EVERY_S:  # one run: its progress
                shown = time.monotonic()
                print(progress_line(study, sorted(running)), flush=True)
            for i, (p, t0, watch) in list(running.items()):
                if p.poll() is None:
                    stall = watch.check(time.monotonic(), how.stall_timeout, how.compile_timeout)
                    if stall is None:
                        continue
                    retry = stop.signum is None and tries[i] <= how.retries
                    print(
                        stall_line(
                            study, stall, _stop_stalled(study, stall), tries[i], how.retries, retry, stop.signum
                        ),
                        flush=True,
                    )
                    with contextlib.suppress(subprocess.TimeoutExpired):  # a process stuck in the kernel (D)
                        p.wait(timeout=KILL_WAIT_S)  # dies when its call returns; its lock then tells the retry
                    stalled.add(i)
                else:
                    stalled.discard(i)
                    retry = None
                del running[i]
                if retry is None:  # it exited: its line printed here
                    t = time.perf_counter() - t0
                    retry = _exited(study, noun, i, p.returncode, t, tries[i], how.retries, stop.signum)
                if retry:
                    pending.insert(0, i)
                elif retry is False and stop.signum is None:
                    failed.append(i)
    outcome(study, stop.signum, failed, f" (their logs: {study.out / 'launch'})", stalled)


def _exited(study: shards.Study, noun: str, i: int, code: int, wall: float, tries: int, retries: int, signum):
    """Shard i's process exited with `code` after `wall` seconds (its line printed): True, restart
    it (it died, and has retries left); False, it failed; None, it finished or a stop signal came."""
    if code == 0:
        print(f"jaxlander: {noun} {i}/{study.n} finished in {wall:.1f} s", flush=True)
        return None
    if signum is not None:
        return None
    if (code < 0 or code >= 128) and tries <= retries:
        print(
            f"jaxlander: {noun} {i}/{study.n} died (exit {code}); restarting it from its newest "
            f"checkpoint (retry {tries} of {retries})",
            flush=True,
        )
        return True
    print(f"jaxlander: {noun} {i}/{study.n} failed (exit {code}): {_last_line(study, i)}", flush=True)
    return False


def progress_line(study: shards.Study, running: list) -> str:
    """One line of a run cut into learners (each runs with --no-progress): every running learner's
    phase and env steps, from its heartbeat (runtime/heartbeat.py)."""
    parts = []
    for i in running:
        beat = heartbeat.read(study.shard_dir(i)) or {"phase": "starting"}
        what = f" {beat['what']}" if beat.get("what") else ""
        parts.append(f"{i}/{study.n} {beat['phase']}{what}, {int(beat.get('env_steps') or 0):,} env steps per agent")
    return "jaxlander: learners " + "; ".join(parts)


def _stop_stalled(study: shards.Study, stall: Stall) -> str:
    """Ask stalled shard process for its stacks, kill it; what became of the stacks."""
    header = f"jaxlander: watchdog: shard {stall.shard}/{study.n} (pid {stall.pid}) stalled: {stall.describe()}"
    return dump_and_kill(stall.pid, str(shards.log_path(study, stall.shard)), header, native=stall.phase == "compiling")


def stall_line(
    study: shards.Study, stall: Stall, stacks: str, tries: int, retries: int, retry: bool, signum, where: str = ""
) -> str:
    """The launcher's one line about a stalled shard that it killed (where: its Ray node and task)."""
    then = (
        f"restarting it from its newest checkpoint (retry {tries} of {retries})"
        if retry
        else "not restarted: a stop signal came"
        if signum is not None
        else f"no retries left ({retries} used): it stops here, for --resume"
    )
    return (
        f"jaxlander: shard {stall.shard}/{study.n} stalled: {stall.describe()}; pid {stall.pid}{where}; "
        f"{stacks}; killed, {then}"
    )


def outcome(study: shards.Study, signum, failed: list, where: str = "", stalled=()) -> None:
    """How a launcher's wait ended: StudyInterrupted after a stop signal, StudyFailed if a shard
    failed (naming `where` its logs are; `stalled`: the failed shards whose last attempt stalled,
    which --resume continues), else nothing."""
    if signum is not None:
        raise StudyInterrupted(signum, study.out)
    if failed:
        hung = [i for i in failed if i in stalled]
        why = f"{'stalled' if len(hung) == len(failed) else 'failed or stalled'} past --retries" if hung else "failed"
        resume = f"; continue with: jaxlander train --resume {study.out}" if hung else ""
        raise StudyFailed(
            f"shard{'s' * (len(failed) > 1)} {', '.join(map(str, sorted(failed)))} {why}{where}; "
            f"the others are kept{resume}"
        )


def _start(study: shards.Study, i: int, argv: list) -> subprocess.Popen:
    log = shards.log_path(study, i)
    log.parent.mkdir(exist_ok=True)
    with open(log, "a") as f:  # the child keeps its own descriptor; child_env: it follows this process
        return subprocess.Popen(
            [sys.executable, "-m", "jaxlander.cli", *argv],
            stdout=f,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=child_env(),
        )


def _last_line(study: shards.Study, i: int) -> str:
    log = shards.log_path(study, i)
    lines = [line for line in log.read_text(errors="replace").splitlines() if line.strip()] if log.exists() else []
    return lines[-1].strip() if lines else f"no output (see {log})"


class StopSignals:
    """While a launcher waits: the stop signals (system/lifeline.py: SIGINT, SIGTERM, SIGUSR2, and
    SIGHUP unless ignored) are recorded in `signum` and handed to `forward(signum)` (the local
    launcher passes them on to its shards); no shard starts after."""

    def __init__(self, forward=None):
        self.forward, self.signum, self.old = forward, None, {}

    def __enter__(self):
        self.old = {s: signal.signal(s, self._handle) for s in stop_signals()}
        return self

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)

    def _handle(self, signum, frame):
        self.signum = signum
        if self.forward is not None:
            self.forward(signum)
