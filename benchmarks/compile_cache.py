"""`compile_s` of `jaxlander train --out DIR` with an empty persistent compilation cache, then again
with the cache that first run filled; and where the second run's compile_s goes.

    python benchmarks/compile_cache.py [--rounds 3] [--min-compile-s 0] [--json out.json] [-- extra train flags]

Each round makes a fresh cache (XDG_CACHE_HOME=<tmp>, so the CLI's default place under it; the
caller's JAX_COMPILATION_CACHE_DIR is dropped) and runs the command twice on it. compile_s is
summary.json's: from the envs' creation to the first loop step's return. Each run also records
jax's compile events (the child mode below) and splits its compile_s window into tracing
(jaxpr_trace), lowering (jaxpr_to_mlir_module), backend compile or cache load (the
backend_compile event wraps both, and the cache key's computation), by program, and the rest
(the first env and device steps, host work).
--min-compile-s sets JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS (jaxlander's own is 0; jax's 1).
The two runs' episodes.csv (less wall_s) must be equal. The machine is shared and noisy: compare
runs of one session only. Prints a table of medians; --json writes every run.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KINDS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace_s",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
    "/jax/core/compile/backend_compile_duration": "compile_or_load_s",
}


def child(events_path: str, argv: list) -> int:
    """Run `jaxlander ARGV` here, writing each compile event's time span and the compile_s window."""
    import jax.monitoring

    from jaxlander import cli
    from jaxlander.runtime import schedule

    spans, window = [], {}
    jax.monitoring.register_event_time_span_listener(
        lambda event, start_time, end_time, **kw: spans.append((event, kw.get("fun_name", ""), start_time, end_time))
    )
    counts = {}
    jax.monitoring.register_event_listener(lambda event, **kw: counts.__setitem__(event, counts.get(event, 0) + 1))
    restart, tick = schedule.Clock.restart, schedule.Clock.tick

    def timed_restart(self):
        window.setdefault("start", time.time())
        return restart(self)

    def timed_tick(self, steps):
        window.setdefault("first_tick", time.time())
        return tick(self, steps)

    schedule.Clock.restart, schedule.Clock.tick = timed_restart, timed_tick
    try:
        return cli.main(argv)
    finally:
        Path(events_path).write_text(json.dumps({"spans": spans, "window": window, "counts": counts}))


def episodes(run: Path) -> list:
    with open(run / "episodes.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def one(out: Path, xdg: Path, extra: list, min_compile_s: float) -> dict:
    events = out.with_suffix(".events.json")
    env = dict(
        os.environ,
        PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        XDG_CACHE_HOME=str(xdg),
        JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=str(min_compile_s),
    )
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    cmd = [sys.executable, __file__, "--child", str(events), "train", "--out", str(out), "--no-progress", *extra]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.exit(f"exit {p.returncode}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
    s = json.loads((out / "summary.json").read_text())
    e = json.loads(events.read_text())
    lo, hi = e["window"]["start"], e["window"]["first_tick"]
    split, by_program = {v: 0.0 for v in KINDS.values()}, {}
    for event, name, start, end in e["spans"]:
        inside = max(0.0, min(end, hi) - max(start, lo))
        if event in KINDS and inside > 0:
            split[KINDS[event]] += inside
            by_program.setdefault(name, {v: 0.0 for v in KINDS.values()})[KINDS[event]] += inside
    top = sorted(by_program.items(), key=lambda kv: -sum(kv[1].values()))
    entries = list(xdg.rglob("*-cache"))
    return {
        "compile_s": s["compile_s"],
        "wall_s": s["wall_s"],
        "process_s": wall,
        "window": split,
        "window_programs": len(by_program),
        "window_top": [{"program": k, **v} for k, v in top[:8]],
        "programs": e["counts"].get("/jax/compilation_cache/compile_requests_use_cache", 0),
        "hits": e["counts"].get("/jax/compilation_cache/cache_hits", 0),
        "written": e["counts"].get("/jax/compilation_cache/cache_misses", 0),
        "entries": len(entries),
        "cache_bytes": sum(p.stat().st_size for p in entries),
        "stderr": p.stderr.strip()[-500:],
        "load": os.getloadavg()[0],
    }


def main() -> None:
    if sys.argv[1:2] == ["--child"]:
        sys.exit(child(sys.argv[2], sys.argv[3:]))
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--min-compile-s", type=float, default=0.0)
    ap.add_argument("--json", default=None)
    ap.add_argument("extra", nargs="*", help="further jaxlander train flags (after --)")
    args = ap.parse_args()
    rounds = []
    for r in range(args.rounds):
        with tempfile.TemporaryDirectory(prefix="jaxlander-compile-cache-") as tmp:
            first = one(Path(tmp) / "first", Path(tmp) / "xdg", args.extra, args.min_compile_s)
            second = one(Path(tmp) / "second", Path(tmp) / "xdg", args.extra, args.min_compile_s)
            same = episodes(Path(tmp) / "first") == episodes(Path(tmp) / "second")
        rounds.append({"first": first, "second": second, "same_episodes": same})
        print(
            f"round {r + 1}: compile_s {first['compile_s']:.2f} -> {second['compile_s']:.2f} "
            f"(x{second['compile_s'] / first['compile_s']:.2f}); {second['hits']}/{second['programs']} programs "
            f"read back, {first['entries']} entries ({first['cache_bytes'] / 1e6:.1f} MB); second run's window "
            + ", ".join(f"{k} {v:.2f}" for k, v in second["window"].items())
            + f"; same episodes: {same}",
            flush=True,
        )
    med = {k: statistics.median(r[k]["compile_s"] for r in rounds) for k in ("first", "second")}
    print(
        f"median compile_s: first {med['first']:.2f} s, second {med['second']:.2f} s "
        f"(x{med['second'] / med['first']:.2f}); all same episodes: {all(r['same_episodes'] for r in rounds)}"
    )
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {"min_compile_s": args.min_compile_s, "extra": args.extra, "rounds": rounds, "median_compile_s": med},
                indent=2,
            )
            + "\n"
        )


if __name__ == "__main__":
    main()
