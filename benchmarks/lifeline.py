"""What following the launcher costs a learner's step (system/lifeline.py).

    python benchmarks/lifeline.py [--rounds 3] [--total-steps 20000] [--blocks 10] [--block 2000] [--no-train]
                                  [--json FILE] [-- extra train flags]

First, in this process: the prctl that asks for the death signal (once per child, at its start;
median of 1000 calls in a child of this one), and one poll of the watch thread, measured as the
CPU time the thread itself uses per poll (time.thread_time) over 2000 polls at 1 ms (median of 5
runs): what it takes from the step every lifeline.POLL_S, whatever the load of the machine.

Then a step's CPU time in this process (time.process_time, which counts every thread's, the
watch thread's included, and not the time spent waiting for a core, so that a loaded machine
moves it little): a small jitted MLP's gradient step and a numpy op, in blocks of --block steps,
blocks without a watch thread, with one at POLL_S and with one at 1 ms alternated, --blocks each,
medians (`--no-train` stops here).

Then, end to end, this script is the launcher: each round it starts `jaxlander train` (default: the fast preset on
LunarLander-v3, `--total-steps` env steps, no evaluation, no checkpoints, unpinned) once in each
mode, the order rotated from round to round, and reads env steps/s from its summary.json
(compiles excluded):

- `none`: no launcher named in the child's environment, so it follows nothing;
- `pdeathsig`: the default on Linux, the kernel's death signal (one prctl at the start);
- `watch`: the fallback elsewhere, a daemon thread that polls getppid() every lifeline.POLL_S;
- `watch-1ms`: the same thread polling every millisecond (1000 times the default rate at
  POLL_S = 1 s), so that its cost, if any, shows above the noise: scale it down by that factor.

Each child says which way it follows (its stderr), and a mode that is not the one asked for
stops the benchmark. Reported: each mode's median env steps/s and its ratio to `none`'s. On a
machine shared with other work only the ratios of one invocation mean anything.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODES = ("none", "pdeathsig", "watch", "watch-1ms")

CHILD = """
import sys
from jaxlander.system import lifeline
mode = sys.argv[1]
if mode.startswith("watch"):
    lifeline._death_signal = lambda signum: False  # as where there is no prctl
if mode == "watch-1ms":
    lifeline._watch.__defaults__ = (0.001,)
follow = lifeline.follow_launcher
def told(*a):
    how = follow(*a)
    print("following:", how, file=sys.stderr, flush=True)
    return how
lifeline.follow_launcher = told
from jaxlander.cli import main
sys.exit(main(sys.argv[2:]))
"""


def run(mode: str, out: Path, flags: list) -> float:
    from jaxlander.system import lifeline

    env = dict(os.environ)
    env.pop(lifeline.ENV, None)
    if mode != "none":
        env = lifeline.child_env(env)
    done = subprocess.run(
        [sys.executable, "-c", CHILD, mode, "train", "--out", str(out), *flags],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    if done.returncode != 0:
        raise SystemExit(f"{mode}: exit {done.returncode}: {done.stderr[-2000:]}")
    expected = {"none": "None", "pdeathsig": "pdeathsig"}.get(mode, "watch")
    if f"following: {expected}" not in done.stderr:
        raise SystemExit(f"{mode}: the child did not follow as asked: {done.stderr[-2000:]}")
    return json.loads((out / "summary.json").read_text())["env_steps_per_s"]


POLLS = """
import os, statistics, sys, threading, time
from jaxlander.system import lifeline
t = []
for _ in range(1000):
    t0 = time.perf_counter()
    lifeline._death_signal(0)  # signal 0: asks for no death signal (clears it), the same call
    t.append(time.perf_counter() - t0)
print(statistics.median(t) * 1e6)
"""


def watch_poll_us(polls: int = 2000, every: float = 0.001) -> float:
    """The CPU time one poll of the watch loop (lifeline._watch's body) uses, in microseconds."""
    import threading
    import time

    launcher, used = os.getppid(), []

    def watch():
        stopped = threading.Event()
        t0 = time.thread_time()
        for _ in range(polls):  # lifeline._watch's loop, counted
            stopped.wait(every)
            if os.getppid() != launcher:
                break
        used.append((time.thread_time() - t0) / polls * 1e6)

    t = threading.Thread(target=watch)
    t.start()
    t.join()
    return used[0]


def step_cpu_us(blocks: int, block: int) -> dict:
    """CPU microseconds per step (process_time / steps) of a learner-like step, per watch mode."""
    import threading
    import time

    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxlander.system import lifeline

    def loss(w, x):
        return jnp.mean(jnp.tanh(jnp.tanh(x @ w[0]) @ w[1]) ** 2)

    grad = jax.jit(jax.grad(loss))
    w = (jnp.ones((8, 64)) * 0.01, jnp.ones((64, 4)) * 0.01)
    x = jnp.ones((32, 8))
    obs = np.zeros((8, 8), np.float32)
    jax.block_until_ready(grad(w, x))
    modes = {"none": None, "watch": lifeline.POLL_S, "watch-1ms": 0.001}
    found = {m: [] for m in modes}
    for k in range(blocks):
        for mode, every in modes.items():
            stopped = threading.Event()
            if every is not None:  # lifeline._watch's loop, stoppable
                parent = os.getppid()

                def watch(every=every, stopped=stopped, parent=parent):
                    while not stopped.wait(every):
                        if os.getppid() != parent:
                            return

                thread = threading.Thread(target=watch, daemon=True)
                thread.start()
            t0 = time.process_time()
            for _ in range(block):
                g = grad(w, x)
                obs = obs * 0.5 + 1.0
            jax.block_until_ready(g)
            found[mode].append((time.process_time() - t0) / block * 1e6)
            stopped.set()
            if every is not None:
                thread.join()
    return {m: statistics.median(v) for m, v in found.items()} | {"blocks": found}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--total-steps", type=int, default=20000)
    parser.add_argument("--blocks", type=int, default=10)
    parser.add_argument("--block", type=int, default=2000)
    parser.add_argument("--no-train", action="store_true", help="the in-process figures only")
    parser.add_argument("--json", type=Path, help="write every figure here")
    parser.add_argument("extra", nargs="*", help="train flags after --, in place of the defaults")
    args = parser.parse_args()
    flags = args.extra or [
        "--preset",
        "fast",
        "--total-steps",
        str(args.total_steps),
        "--eval-episodes",
        "0",
        "--checkpoint-every",
        "0",
        "--no-progress",
        "--no-pin-cpu",
    ]
    prctl_us = float(
        subprocess.run([sys.executable, "-c", POLLS], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    )
    polls = [watch_poll_us() for _ in range(5)]
    from jaxlander.system import lifeline

    print(
        f"prctl: {prctl_us:.2f} us once per child; one watch poll: {statistics.median(polls):.2f} us of CPU "
        f"every {lifeline.POLL_S:g} s",
        flush=True,
    )
    steps = step_cpu_us(args.blocks, args.block)
    print("step CPU us: " + ", ".join(f"{m} {steps[m]:.2f}" for m in ("none", "watch", "watch-1ms")), flush=True)
    result = {
        "prctl_us": prctl_us,
        "watch_poll_cpu_us": polls,
        "median_watch_poll_cpu_us": statistics.median(polls),
        "poll_s": lifeline.POLL_S,
        "step_cpu_us": steps,
    }
    if not args.no_train:
        rates = {m: [] for m in MODES}
        with tempfile.TemporaryDirectory() as tmp:
            for k in range(args.rounds):
                order = MODES[k % len(MODES) :] + MODES[: k % len(MODES)]
                for mode in order:
                    rates[mode].append(run(mode, Path(tmp) / f"{mode}-{k}", flags))
                    print(f"round {k} {mode}: {rates[mode][-1]:.1f} env steps/s", flush=True)
        median = {m: statistics.median(v) for m, v in rates.items()}
        result |= {
            "flags": flags,
            "rounds": args.rounds,
            "env_steps_per_s": rates,
            "median_env_steps_per_s": median,
            "ratio_to_none": {m: median[m] / median["none"] for m in MODES},
        }
    result["loadavg_1m_at_end"] = os.getloadavg()[0]
    print(json.dumps({k: v for k, v in result.items() if k not in ("env_steps_per_s", "watch_poll_cpu_us")}, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
