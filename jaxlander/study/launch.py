"""`jaxlander train --shards N | --shard I/N | --merge OUT`: a study's shards, and who runs them.

A study (shards.py) is N independent populations, each its own run directory OUT/shards/<i>/.
Every shard runs the same way: `jaxlander train --resume OUT --shard i/N`, which starts shard i
or continues it from its newest checkpoint (checkpoints resume bitwise), in one process. The
launchers only decide where those processes run and restart the ones that die:

- `local`: subprocesses on this machine, as many at once as its cores allow, each confined to
  `--cpus-per-shard` cores of its own claimed through cores.py (so shards, and other jaxlander
  runs, never share a core); inside them the one-host placement (placement.plan) puts the loop
  and env workers as it would for a run alone on those cores.
- `ray` (rayshards.py): one Ray task per shard with its CPUs (and GPUs) as resources.

A shard that dies (killed, its node lost) is started again, up to --retries times, and resumes
from its newest checkpoint; one that fails (an env error, bad input) is not, as it would fail
again. SIGINT, SIGTERM and SIGUSR2 (SLURM's preemption warning) sent to the launcher are passed
on to its shards, which checkpoint and exit; `--resume OUT` continues every unfinished shard.
When every shard is done, merge.py writes OUT's merged logs and summary.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from jaxlander.system import cores
from jaxlander.runtime import rundir
from jaxlander.study import shards
from jaxlander.config.experiment import ConfigError
from jaxlander.errors import warn

LAUNCHERS = ("local", "ray")
SHARD_FLAGS = ("shards", "shard", "merge", "launcher", "ray_address", "cpus_per_shard", "gpus_per_shard", "retries")


def add_flags(parser) -> None:
    """The study flags of `jaxlander train`."""
    parser.add_argument("--shards", type=int, default=None, metavar="N",
                        help="split the agents (seeds x grid) into N populations, each its own run directory "
                             "OUT/shards/<i>/, run by --launcher; merged into OUT when all are done")
    parser.add_argument("--shard", default=None, metavar="I/N",
                        help="run shard I of N (from 0) in this process, e.g. as a SLURM array task; it "
                             "continues the shard if it has started already")
    parser.add_argument("--launcher", choices=LAUNCHERS, default=None,
                        help="where --shards run: local processes (default) or Ray tasks (pip install "
                             "'jaxlander[ray]')")
    parser.add_argument("--ray-address", default=None, metavar="ADDR",
                        help="the Ray cluster (default $RAY_ADDRESS; neither: a local Ray starts)")
    parser.add_argument("--cpus-per-shard", type=int, default=None, metavar="K",
                        help="cores each shard claims and runs on (local default: this machine's cores / "
                             "shards, a local Ray too; on a Ray cluster: 1 + --env-workers, or 2)")
    parser.add_argument("--gpus-per-shard", type=float, default=None, metavar="G",
                        help="GPUs (or a fraction) each Ray task asks for")
    parser.add_argument("--retries", type=int, default=None, metavar="R",
                        help="times a shard that dies is restarted from its newest checkpoint (default 3)")
    parser.add_argument("--merge", default=None, metavar="OUT",
                        help="merge the finished shards of study OUT into OUT's logs and summary.json")


def wanted(ns) -> bool:
    """Whether the train command is about a study (and so handled here)."""
    return any(getattr(ns, f, None) is not None for f in SHARD_FLAGS) or (
        ns.resume is not None and shards.is_study(ns.resume))


def main(ns) -> int:
    """`jaxlander train` for a study; raises UsageError/ConfigError (one line, exit 2)."""
    from jaxlander.study.merge import merge
    from jaxlander.runtime.runlog import print_summary

    _check_flags(ns)
    if ns.merge is not None:
        print_summary(ns.merge, merge(ns.merge))
        return 0
    study = _study(ns)
    if study is None:  # --print-config
        return 0
    if ns.shard is not None:
        return run_one(ns, study, shards.parse_shard(ns.shard)[0])
    cores.release(cores.held())  # the CLI's early claim: this process only waits, the shards take the cores
    with rundir.run_lock(study.out):  # one launcher per study: a second one (say a second --resume) stops here
        todo = study.unfinished()
        code = _launcher(ns)(study, todo, ns) if todo else 0
        if code != 0:
            return code
        print_summary(study.out, merge(study.out))
    return 0


def _launcher(ns):
    if ns.launcher == "ray":
        from jaxlander.study import rayshards

        return rayshards.launch
    return launch_local


def _check_flags(ns) -> None:
    from jaxlander.cli import UsageError, _explicit_config_flags

    given = [f for f in SHARD_FLAGS if getattr(ns, f, None) is not None]
    if ns.merge is not None:
        others = [f for f in given if f != "merge"] + [f for f in ("resume", "out", "config") if getattr(ns, f)]
        if others or _explicit_config_flags(ns) or ns.preset:
            raise UsageError("--merge OUT merges a finished study as it is; give it alone")
        return
    if ns.shards is None and ns.shard is None and not (ns.resume is not None and shards.is_study(ns.resume)):
        raise UsageError(f"{', '.join('--' + f.replace('_', '-') for f in given)} {'need' if len(given) > 1 else 'needs'} "
                         f"--shards N, --shard I/N or --resume of a sharded study")
    if ns.shards is not None and ns.shard is not None:
        raise UsageError("give --shards N (launch them all) or --shard I/N (run one here), not both")
    if ns.shards is not None and ns.resume is not None:
        raise UsageError("--resume continues the study's own shards; do not give --shards with it")
    if ns.shard is not None and any(getattr(ns, f) is not None for f in
                                    ("launcher", "ray_address", "gpus_per_shard", "retries")):
        raise UsageError("--shard I/N runs one shard in this process; --launcher, --ray-address, "
                         "--gpus-per-shard and --retries are for --shards N and --resume")
    if ns.launcher != "ray" and (ns.ray_address is not None or ns.gpus_per_shard is not None):
        raise UsageError("--ray-address and --gpus-per-shard need --launcher ray")
    for flag, value, low in (("--cpus-per-shard", ns.cpus_per_shard, 1), ("--retries", ns.retries, 0),
                             ("--gpus-per-shard", ns.gpus_per_shard, 0)):
        if value is not None and value < low:
            raise UsageError(f"{flag} must be >= {low}, got {value}")
    if ns.launcher == "ray":
        from jaxlander.study.rayshards import import_ray

        import_ray()  # without the extra: one line now, before anything is written
    if ns.track:
        raise UsageError("--track is not supported for a sharded study yet; track a shard's run directory")
    if ns.resume is not None and (ns.config is not None or ns.print_config or ns.out is not None):
        raise UsageError("--resume continues the study OUT in place with its own config; do not give --out, "
                         "--config or --print-config with it")


def _study(ns):
    """The study to run: the one in --resume, or the one the flags describe (made in --out)."""
    from jaxlander.cli import _check_creatable, _check_same_config, config_from_args

    if ns.resume is not None:
        study = shards.open_study(ns.resume)
        if ns.shard is not None and shards.parse_shard(ns.shard)[1] != study.n:
            raise ConfigError(f"--shard {ns.shard}: the study in {ns.resume} has {study.n} shards")
        _check_same_config(ns, study.config)
        if ns.shard is None and (study.out / "summary.json").exists():
            from jaxlander.errors import AlreadyFinished

            raise AlreadyFinished(f"{study.out} has already finished (every shard done, merged); nothing to resume")
        return study
    config = config_from_args(ns)
    n = ns.shards if ns.shards is not None else shards.parse_shard(ns.shard)[1]
    shards.split(config, n)  # bad --shards / --shard: one line before anything is written
    if ns.print_config:
        from jaxlander.config.files import to_toml

        print(to_toml(config), end="")
        return None
    out = Path(ns.out or os.path.join("runs", time.strftime("%Y%m%d-%H%M%S")))
    _check_creatable(out)
    return shards.create(out, config, n, fresh=ns.shard is None)


def run_one(ns, study: shards.Study, i: int) -> int:
    """Train shard i of `study` in this process, or continue it; prints its summary."""
    from jaxlander.runtime import checkpoint
    from jaxlander.cli import _out_of_memory_is_one_line
    from jaxlander.runtime.runlog import print_summary
    from jaxlander.system.placement import default_pin_cpu
    from jaxlander.api.training import resume, train

    config, run_dir = study.shard_config(i), study.shard_dir(i)
    if study.finished(i):
        from jaxlander.errors import AlreadyFinished

        raise AlreadyFinished(f"shard {i}/{study.n} of {study.out} has already finished; nothing to resume")
    if ns.cpus_per_shard:
        confine(ns.cpus_per_shard)
    pin = False if ns.no_pin_cpu or config.async_envs or config.overlap else default_pin_cpu(not ns.no_env_worker)
    started = study.started(i)
    found = checkpoint.checkpoints(run_dir) if started else []
    shards.record_attempt(study, i, node=_ray_node(), cores=cores.allowed(),
                          resumes_from=found[0].name if found else None)

    def same(saved):
        if saved != config:
            raise ConfigError(f"{run_dir}/config.json is not shard {i} of the study in {study.out}")

    with _out_of_memory_is_one_line(run_dir, config):
        if started:
            result = resume(run_dir, progress=not ns.no_progress, pin_cpu=pin, check=same,
                            compile_cache=not ns.no_compile_cache)
        else:
            result = train(config, out=run_dir, progress=not ns.no_progress, pin_cpu=pin,
                           compile_cache=not ns.no_compile_cache)
    print_summary(run_dir, result.summary)
    return 0


def confine(k: int) -> list:
    """Claim `k` free cores (the loop's core, claimed by the CLI first thing, among them) and run
    this process on them only, so placement.plan picks from them. Call it before JAX runs."""
    allowed = cores.allowed()
    held = [c for c in cores.held() if c in allowed]
    got = cores.claim(held + [c for c in sorted(allowed, reverse=True) if c not in held], k)
    cores.release([c for c in held if c not in got])
    if got and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, set(got))
    elif not got:
        warn("every allowed core is claimed by other jaxlander processes; this shard shares them")
    return got


def _ray_node():
    """The Ray node this process runs on, in a Ray task; else None."""
    if "ray" not in sys.modules:
        return None
    try:
        import ray

        return ray.get_runtime_context().get_node_id() if ray.is_initialized() else None
    except Exception:  # noqa: BLE001 - only a label in the attempt record
        return None


def shard_argv(study: shards.Study, i: int, cpus: int, ns) -> list:
    """The `jaxlander train` arguments that start or continue shard i (what every launcher runs)."""
    extra = [f for f, on in (("--no-env-worker", ns.no_env_worker), ("--no-pin-cpu", ns.no_pin_cpu),
                             ("--no-compile-cache", ns.no_compile_cache)) if on]
    return ["train", "--resume", str(study.out), "--shard", f"{i}/{study.n}", "--cpus-per-shard", str(cpus),
            "--no-progress", *extra]


def launch_local(study: shards.Study, todo: list, ns) -> int:
    """Run the shards in `todo` as processes on this machine (--cpus-per-shard cores each)."""
    allowed = cores.allowed() or [0]
    cpus = ns.cpus_per_shard or max(1, len(allowed) // len(todo))
    return run_local(study, todo, cpus, max(1, len(allowed) // cpus), 3 if ns.retries is None else ns.retries,
                     lambda i: shard_argv(study, i, cpus, ns))


def run_local(study: shards.Study, todo: list, cpus: int, parallel: int, retries: int, argv) -> int:
    """Run shards `todo` as `python -m jaxlander.cli <argv(i)>` processes, `parallel` at once, each
    restarted up to `retries` times if it dies. Returns 0, 1 (a shard failed) or 128 + signal."""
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
    return outcome(study, stop.signum, failed, f" (their logs: {study.out / 'launch'})")


def outcome(study: shards.Study, signum, failed: list, where: str = "") -> int:
    """A launcher's exit status once its shards are done: 128 + signal after a stop signal, 1 if a
    shard failed (named on stderr with `where` its logs are), else 0."""
    if signum is not None:
        return interrupted(study, signum)
    if failed:
        print(f"jaxlander: error: shard{'s' * (len(failed) > 1)} {', '.join(map(str, failed))} failed{where}; "
              f"the others are kept", file=sys.stderr)
        return 1
    return 0


def interrupted(study: shards.Study, signum: int) -> int:
    print(f"jaxlander: interrupted by {signal.Signals(signum).name}; the shards saved checkpoints; "
          f"continue with: jaxlander train --resume {study.out}", file=sys.stderr)
    return 128 + signum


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


