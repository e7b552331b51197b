"""`jaxlander bench`: the speed table of the machine it runs on, from an installed package.

For each preset (api/ceilings.py measures them): env-only, learner, device-only, the serial and
overlapped ceilings, end to end (with an env worker, and on 1 core) and each as a fraction of its
ceiling. Then population scaling (the report preset's `jaxlander train --seeds 0-(P-1)` as the CLI
runs it, learners included, for each P) and the compile time of one run, cold (an empty
compilation cache in a temporary directory) and cached (the same cache, again). Every run is a
fresh process; `prepare` pins this one to one core first, as `jaxlander train` runs its learner.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import jax

from jaxlander import __version__
from jaxlander.api.ceilings import SETTINGS, Machine, measure, pin_process_to_one_core, train_child
from jaxlander.config import preset
from jaxlander.envs.vector import check_env
from jaxlander.system import compile_cache

PRESETS = ("report", "fast")
AGENTS = (1, 2, 4, 8)


@dataclass(frozen=True)
class Sizes:
    """How long each measurement runs."""

    steps: int  # env steps (per agent) of each end-to-end run of a preset
    repeats: int  # repeats of each preset's measurements (medians reported)
    calls: int  # device calls per repeat of the learner, act and device-only rates
    population_steps: int  # env steps per agent of each population run
    compile_steps: int  # env steps of each compile-time run


DEFAULT = Sizes(steps=20_000, repeats=3, calls=2000, population_steps=15_000, compile_steps=500)
QUICK = Sizes(steps=2000, repeats=1, calls=200, population_steps=500, compile_steps=100)


def cpu_name() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo), else what `platform` knows."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_record(machine: Machine) -> dict:
    """The machine and versions; `usable_cores` those the runs may use (read before the pinning)."""
    return {
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "usable_cores": len(machine.cores),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlander": __version__,
        "backend": jax.default_backend(),
    }


_CLI_CHILD = """
import json, os, sys
os.sched_setaffinity(0, set(json.loads(sys.argv[1])))  # every core again, before the CLI claims its own
from jaxlander.cli import main
sys.exit(main(sys.argv[2:]))
"""


def population_run(agents: int, steps: int, machine: Machine, out: Path) -> dict:
    """`jaxlander train --preset report --seeds 0-(agents-1)` (its default learners) in a fresh
    process: its aggregate env steps/s, wall and compile seconds, and its learners."""
    argv = ["train", "--preset", "report", "--algo", "double_dqn", "--seeds", f"0-{agents - 1}"]
    argv += ["--total-steps", str(steps), "--eval-episodes", "0", "--no-stop-when-solved"]
    argv += ["--checkpoint-every", "0", "--no-progress", "--out", str(out)]
    proc = subprocess.run(
        [sys.executable, "-c", _CLI_CHILD, json.dumps(list(machine.cores)), *argv], capture_output=True, text=True
    )
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"the population run of {agents} agents failed (exit {proc.returncode}): {tail}")
    s = json.loads((out / "summary.json").read_text())
    learners = (s.get("placement") or {}).get("learners", 1)
    keys = ("env_steps_per_s", "wall_s", "compile_s")
    return {"agents": agents, "learners": learners, **{k: s.get(k) for k in keys}}


def scaling(runs: list) -> list:
    """Each population run with its speed-up over the 1-agent run (the first one, of fewest agents)
    and its fraction of linear scaling (agents × the 1-agent rate)."""
    base = runs[0]["env_steps_per_s"] / runs[0]["agents"]
    return [
        {**r, "over_one_agent": r["env_steps_per_s"] / base, "of_linear": r["env_steps_per_s"] / (r["agents"] * base)}
        for r in runs
    ]


def compile_times(steps: int, machine: Machine) -> dict:
    """compile_s of one report-preset run with an empty compilation cache (a temporary directory),
    then of the same run again with the cache the first one filled."""
    config = preset("report", "double_dqn").replace(total_steps=steps, eval_episodes=0, stop_when_solved=False)
    with tempfile.TemporaryDirectory(prefix="jaxlander-bench-cache-") as cache:
        cold = train_child(config, machine, pin_cpu=True, compile_cache=cache)["compile_s"]
        cached = train_child(config, machine, pin_cpu=True, compile_cache=cache)["compile_s"]
    return {"cold_s": cold, "cached_s": cached, "cached_over_cold": cached / cold}


def prepare() -> Machine:
    """What `jaxlander bench` does before it measures, before JAX runs anything: read the cores a
    fresh run may use, then pin this process to one core and use the compilation cache, as
    `jaxlander train` runs its learner (a second bench compiles its device programs faster)."""
    machine = Machine.here()
    pin_process_to_one_core()
    compile_cache.apply(True)
    return machine


def run(machine: Machine, presets=PRESETS, agents=AGENTS, sizes: Sizes = DEFAULT, log=print) -> dict:
    """Every measurement, each end-to-end run a fresh process allowed `machine`'s cores: the bench's
    record, as `--json` writes it."""
    started = time.perf_counter()
    say = lambda text: log(f"{text} (at {time.perf_counter() - started:.0f} s)")
    spec = check_env("LunarLander-v3")
    results = []
    for name in presets:
        say(f"measuring the {name} preset")
        results.append(measure(SETTINGS[name](), name, sizes.steps, sizes.repeats, spec, machine, sizes.calls))
    runs = []
    with tempfile.TemporaryDirectory(prefix="jaxlander-bench-") as tmp:
        for p in sorted(agents):
            say(f"a population of {p} agent(s)")
            runs.append(population_run(p, sizes.population_steps, machine, Path(tmp) / f"agents-{p}"))
    say("compile time, cold and cached")
    compiled = compile_times(sizes.compile_steps, machine)
    return {
        "machine": machine_record(machine),
        "sizes": asdict(sizes),
        "presets": results,
        "population": {"preset": "report", "steps_per_agent": sizes.population_steps, "runs": scaling(runs)},
        "compile": compiled,
        "bench_s": time.perf_counter() - started,
    }


def table(record: dict) -> str:
    """The record as the tables `jaxlander bench` prints."""
    head = ("preset", "env-only", "learner", "device", "serial", "overlap", "e2e", "e2e 1core", "e2e/ovl")
    lines = ["".join(f"{h:>10}" if i else f"{h:<8}" for i, h in enumerate(head))]
    for r in record["presets"]:
        m = r["median"]
        cols = ("env_only", "learner_grad_steps_per_s", "device_only", "serial_ceiling", "overlapped_ceiling")
        row = [f"{r['setting']:<8}"] + [f"{m[c]:>10,.0f}" for c in cols]
        row += [f"{m['end_to_end']:>10,.0f}", f"{m['end_to_end_one_core']:>10,.0f}"]
        lines.append("".join(row) + f"{r['end_to_end_fraction']['overlapped']:>10.2f}")
    lines.append("fractions of their ceilings (device-only / device, e2e 1 core / serial, e2e / overlapped):")
    for r in record["presets"]:
        f = r["fraction_of_ceiling"]
        lines.append(
            f"  {r['setting']:<8}{f['device_only']:>6.2f}{f['end_to_end_one_core']:>6.2f}{f['end_to_end']:>6.2f}"
        )
    pop = record["population"]
    lines.append(f"population scaling ({pop['preset']} preset, {pop['steps_per_agent']:,} env steps per agent):")
    lines.append(f"  {'agents':>6}{'learners':>9}{'env steps/s':>13}{'x 1 agent':>10}{'of linear':>10}")
    for r in pop["runs"]:
        lines.append(
            f"  {r['agents']:>6}{r['learners']:>9}{r['env_steps_per_s']:>13,.0f}"
            f"{r['over_one_agent']:>10.2f}{r['of_linear']:>10.2f}"
        )
    c = record["compile"]
    lines.append(
        f"compile (report preset): cold {c['cold_s']:.2f} s, cached {c['cached_s']:.2f} s ({c['cached_over_cold']:.2f})"
    )
    return "\n".join(lines)
