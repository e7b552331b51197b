"""The host loop's per-step pieces of two trees, timed alternately in one process.

    python benchmarks/host_loop_ab.py OLD_TREE [--envs 1 4] [--rounds 7] [--calls 20000]

`Slots.rows` (a vector step's device input), `records.account` (a step's accounting, no episode
ending) and `RunLog.progress` (the progress bar's per-step update) of OLD_TREE's
jaxlander/runtime/{slots,records,runlog}.py, loaded beside this tree's (their imports resolve to
this tree's package), called on the same inputs: the report preset's shapes (1 env per agent) and
the fast preset's (4). Each round times every piece of both trees (`--calls` calls each), old and
new alternating; the minimum over the rounds is kept per piece (the least disturbed: this machine
is shared). Checks the two trees' rows are bitwise equal. Prints µs per call and new/old, and
writes results/host_loop_ab.json beside this file.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from jaxlander.config import preset
from jaxlander.runtime import records, runlog, slots
from jaxlander.runtime.slots import EnvStep


def _load(tree: Path, name: str):
    spec = importlib.util.spec_from_file_location(f"old_{name}", tree / "jaxlander" / "runtime" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def _slots(module, n: int, obs):
    s = object.__new__(module.Slots)  # only what rows() reads
    s.index, s.n, s.obs, s.actions = [0], n, obs, np.arange(n, dtype=np.int64).reshape(1, n) % 4
    return s


class _Bar:
    def update(self, steps, records, eps, rate):
        pass


def pieces(module_slots, module_records, module_runlog, n: int):
    """name -> a no-argument call of the piece (fresh records each round, so none stops)."""
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, 8)).astype(np.float32)
    done = np.zeros(n, bool)
    step = EnvStep(rng.normal(size=(n, 8)).astype(np.float32), rng.normal(size=n), done, done, {}, done)
    s = _slots(module_slots, n, obs)
    cfg = preset("report", "double_dqn")
    recs = [module_records.AgentRecord(0, 0, cfg)]
    rules = module_records.StopRules.of(cfg.replace(total_steps=10**12))
    active = np.ones(1, bool)
    log = object.__new__(module_runlog.RunLog)
    log.bar = _Bar()
    eps = np.full(1, 0.5)
    return {
        "rows": lambda: s.rows(step),
        "account": lambda: module_records.account(recs, [0], [], active, n, rules, 0.0),
        "progress": lambda: log.progress(n, recs, [0], eps, 100.0),
    }


def _time(fn, calls: int) -> float:
    t = time.perf_counter()
    for _ in range(calls):
        fn()
    return 1e6 * (time.perf_counter() - t) / calls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("old", type=Path)
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--calls", type=int, default=20_000)
    args = ap.parse_args()
    old = tuple(_load(args.old.resolve(), m) for m in ("slots", "records", "runlog"))
    new = (slots, records, runlog)
    results = {}
    for n in args.envs:
        trees = {"old": pieces(*old, n), "new": pieces(*new, n)}
        assert np.array_equal(trees["old"]["rows"](), trees["new"]["rows"]()), "rows differ"
        best = {t: {k: float("inf") for k in trees[t]} for t in trees}
        for _ in range(args.rounds):
            for k in trees["old"]:
                for t in ("old", "new"):
                    best[t][k] = min(best[t][k], _time(trees[t][k], args.calls))
        results[f"envs{n}"] = {
            k: {"old_us": best["old"][k], "new_us": best["new"][k], "new_over_old": best["new"][k] / best["old"][k]}
            for k in best["old"]
        }
        total = {t: sum(best[t].values()) for t in best}
        results[f"envs{n}"]["sum"] = {
            "old_us": total["old"],
            "new_us": total["new"],
            "new_over_old": total["new"] / total["old"],
        }
        for k, v in results[f"envs{n}"].items():
            times = f"old {v['old_us']:7.2f} us  new {v['new_us']:7.2f} us"
            print(f"{n} env(s)  {k:<9} {times}  new/old {v['new_over_old']:.2f}")
    out = {
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()},
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "load": os.getloadavg(),
        "old": str(args.old),
        "rounds": args.rounds,
        "calls": args.calls,
        "results": results,
    }
    path = Path(__file__).parent / "results" / "host_loop_ab.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
