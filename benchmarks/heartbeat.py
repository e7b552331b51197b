"""What the heartbeat costs, and the longest silences of a healthy run (the watchdog's defaults).

    python benchmarks/heartbeat.py cost [--pairs 5] [--total-steps 20000]
    python benchmarks/heartbeat.py silences [--load 6] [--no-compile-cache] [-- extra train flags]
    python benchmarks/heartbeat.py checkpoint [--agents 8] [--load 16]

`cost`: the loop's `beat()` per call (a clock check; 7 rounds of 1,000,000 calls, median), one
write of heartbeat.json (median of 500), and the default command (fast preset, LunarLander-v3)
trained `--pairs` times each with its beats and with them stubbed out (Heartbeat.beat a no-op),
alternated in one process: env steps/s from summary.json (compiles excluded), medians.

`silences`: one run of `jaxlander train` (default: the default command cut to 30,000 env steps,
with a final evaluation of 100 episodes and a checkpoint every 10,000 steps) in a child process
whose heartbeat writes are all recorded, while `--load` busy processes compete for the cores.
Reported: the process's start to its first beat (imports, placement), the longest silence of
each phase (from one write to the next), each compile's duration by program, the longest
checkpoint save and the final evaluation's length. The longest healthy silence outside a compile
is what --stall-timeout must exceed; the longest compile (or start) what --compile-timeout must.
`checkpoint`: a checkpoint of `--agents` report-preset agents with full 1,000,000-row buffers
saved and loaded (as checkpoint_io.py does) with its progress calls timed, while `--load` busy
processes compete: each one's length and its longest silence between two progress calls.
--json writes every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

RECORDER = """
import json, sys, time
from jaxlander.runtime import heartbeat
log = open(sys.argv[1], "a")
write = heartbeat.Heartbeat.write
def recording(self):
    write(self)
    if self.path is not None:
        log.write(json.dumps([time.time(), self.phase, self.what, self.env_steps]) + "\\n")
        log.flush()
heartbeat.Heartbeat.write = recording
from jaxlander.cli import main
sys.exit(main(sys.argv[2:]))
"""


def busy(n: int) -> list:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def cost(args) -> dict:
    from jaxlander import Execution, preset, train
    from jaxlander.runtime import heartbeat

    with tempfile.TemporaryDirectory() as tmp:
        beat = heartbeat.Heartbeat(Path(tmp))
        per_call = []
        for _ in range(7):
            t = time.perf_counter()
            for i in range(1_000_000):
                beat.beat(i)
            per_call.append((time.perf_counter() - t) / 1_000_000 * 1e9)
        writes = []
        for _ in range(500):
            t = time.perf_counter()
            beat.write()
            writes.append((time.perf_counter() - t) * 1e6)
        config = preset("fast").replace(total_steps=args.total_steps, eval_episodes=0)
        rates, real = {"beats": [], "stubbed": []}, heartbeat.Heartbeat.beat
        for k in range(args.pairs):
            for name in ("beats", "stubbed") if k % 2 == 0 else ("stubbed", "beats"):
                heartbeat.Heartbeat.beat = real if name == "beats" else (lambda self, env_steps=None: None)
                out = Path(tmp) / f"{name}-{k}"
                train(config, out=out, execution=Execution(pin_cpu="auto", checkpoint_every=0))
                rates[name].append(json.loads((out / "summary.json").read_text())["env_steps_per_s"])
                print(name, round(rates[name][-1], 1), flush=True)
        heartbeat.Heartbeat.beat = real
    result = {
        "beat_ns": per_call,
        "write_us": statistics.median(writes),
        "env_steps_per_s": rates,
        "median_beat_ns": statistics.median(per_call),
        "median_rate": {k: statistics.median(v) for k, v in rates.items()},
    }
    print(json.dumps({k: v for k, v in result.items() if k.startswith("median") or k == "write_us"}, indent=2))
    return result


def silences(args, extra: list) -> dict:
    load = busy(args.load)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            record, out = Path(tmp) / "beats.jsonl", Path(tmp) / "run"
            flags = extra or ["--total-steps", "30000", "--eval-episodes", "100", "--checkpoint-every", "10000"]
            if args.no_compile_cache:
                flags.append("--no-compile-cache")
            t0 = time.time()
            subprocess.run(
                [sys.executable, "-c", RECORDER, str(record), "train", "--out", str(out), "--no-progress", *flags],
                check=True,
                cwd=ROOT,
            )
            beats = [json.loads(line) for line in record.read_text().splitlines()]
            load_avg = os.getloadavg()
    finally:
        for p in load:
            p.kill()
    gaps, compiles = {}, []
    for (t, phase, what, _), (t_next, *_) in zip(beats, beats[1:]):
        gaps[phase] = max(gaps.get(phase, 0.0), t_next - t)
        if phase == "compiling":
            compiles.append((what, t_next - t))
    saves, evals = spans(beats, "checkpointing"), spans(beats, "evaluating")
    result = {
        "load": args.load,
        "loadavg_1m_at_end": load_avg[0],
        "flags": flags,
        "start_to_first_beat_s": beats[0][0] - t0,
        "longest_silence_s": gaps,
        "compiles": sorted(compiles, key=lambda c: -c[1])[:8],
        "longest_compile_s": max(c for _, c in compiles),
        "checkpoint_saves_s": saves,
        "evaluations_s": evals,
    }
    print(json.dumps(result, indent=2))
    return result


def checkpoint_silences(args) -> dict:
    import jax.numpy as jnp
    import numpy as np

    from jaxlander import Population
    from jaxlander.algorithms.dqn import make_agent
    from jaxlander.config import preset
    from jaxlander.envs.vector import check_env
    from jaxlander.runtime import checkpoint

    spec = check_env("LunarLander-v3")
    config = preset("report", "double_dqn").replace(seeds=tuple(range(args.agents)))
    pop = Population(make_agent(config, spec.obs_dim, spec.num_actions), args.agents)
    state = pop.init_from_seeds(config.seeds)
    rows = np.random.default_rng(0).normal(size=state.buffer.rows.shape).astype(np.float32)
    state = state.replace(
        buffer=state.buffer.replace(
            rows=jnp.asarray(rows), size=jnp.full(state.buffer.size.shape, config.buffer_size, jnp.int32)
        )
    )
    load, result = busy(args.load), {"agents": args.agents, "busy": args.load}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for what in ("save", "load"):
                times = [time.perf_counter()]
                progress = lambda: times.append(time.perf_counter())
                if what == "save":
                    checkpoint.save(tmp, state, config, spec, {}, {"x": np.zeros(1)}, step=1, keep=1, progress=progress)
                else:
                    checkpoint.load_latest(tmp, progress=progress)
                times.append(time.perf_counter())
                result[what] = {
                    "s": times[-1] - times[0],
                    "calls": len(times) - 2,
                    "longest_silence_s": max(b - a for a, b in zip(times, times[1:])),
                }
        result["loadavg_1m_at_end"] = os.getloadavg()[0]
    finally:
        for p in load:
            p.kill()
    print(json.dumps(result, indent=2))
    return result


def spans(beats: list, phase: str) -> list:
    """The lengths of the stretches of `phase` (compiles inside it included): from its first write
    to the next write of another phase."""
    found, start = [], None
    for t, p, *_ in beats:
        if p == phase and start is None:
            start = t
        elif p not in (phase, "compiling") and start is not None:
            found.append(t - start)
            start = None
    return found


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("cost", "silences", "checkpoint"))
    ap.add_argument("--agents", type=int, default=8, help="agents of full 1M-row buffers (checkpoint)")
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--total-steps", type=int, default=20_000)
    ap.add_argument("--load", type=int, default=0, help="busy processes beside the run (silences)")
    ap.add_argument("--no-compile-cache", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("extra", nargs="*", help="after --: the train flags of `silences`")
    args = ap.parse_args()
    result = (
        {"cost": cost, "checkpoint": checkpoint_silences}[args.what](args)
        if args.what != "silences"
        else silences(args, args.extra)
    )
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
