"""The tune's quality study (issue 27): a tuned config against the fast preset, on held-out seeds.

    python benchmarks/tune_quality.py TUNED_RUN BASELINE_RUN [--json OUT.json]

Each argument is a finished `jaxlander train` run directory of the same seeds (the README's study:
`train --config TUNE_DIR/best.toml --seeds 100-109` and `train --preset fast --total-steps
100000 --seeds 100-109`). Per run: the greedy evaluation of each seed's kept params (summary.json's
`eval_mean`: `--eval-episodes` episodes of the params `--params` names), their IQM with its 95%
stratified-bootstrap CI (rliable, as experiments/reproduce_report.py), how many land (≥ 200), the
env steps and wall time; then the 95% bootstrap CI of IQM(tuned) − IQM(baseline), resampling
each run's seeds. Needs the `[experiments]` extra (rliable).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
from reproduce_report import iqm_ci, iqm_difference_ci  # noqa: E402


def run_stats(run: Path) -> dict:
    summary = json.loads((run / "summary.json").read_text())
    agents = sorted(summary["agents"], key=lambda a: a["seed"])
    evals = np.array([a["eval_mean"] for a in agents], float)
    return {
        "run": str(run),
        "seeds": [a["seed"] for a in agents],
        "eval_per_seed": evals.round(2).tolist(),
        "eval_iqm": iqm_ci(evals),
        "eval_mean": float(evals.mean()),
        "landed": int((evals >= 200).sum()),
        "env_steps": int(sum(a["env_steps"] for a in agents)),
        "wall_s": summary["wall_s"],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tuned", type=Path)
    ap.add_argument("baseline", type=Path)
    ap.add_argument("--json", type=Path, default=None)
    ns = ap.parse_args(argv)
    np.random.seed(0)  # rliable's bootstrap draws from numpy's global RNG: the same CIs every time
    tuned, base = run_stats(ns.tuned), run_stats(ns.baseline)
    if tuned["seeds"] != base["seeds"]:
        raise SystemExit(f"the runs trained other seeds: {tuned['seeds']} and {base['seeds']}")
    a = np.array(tuned["eval_per_seed"])
    b = np.array(base["eval_per_seed"])
    result = {"tuned": tuned, "baseline": base, "iqm_difference_ci": iqm_difference_ci(a, b)}
    for name, s in (("tuned", tuned), ("baseline", base)):
        iqm, lo, hi = s["eval_iqm"]
        print(
            f"{name}: {s['run']}: eval IQM {iqm:.1f} [{lo:.1f}, {hi:.1f}], mean {s['eval_mean']:.1f}, "
            f"{s['landed']}/{len(s['seeds'])} land (>= 200), {s['env_steps']:,} env steps, {s['wall_s']:.0f} s"
        )
    lo, hi = result["iqm_difference_ci"]
    print(f"IQM(tuned) - IQM(baseline): 95% CI [{lo:.1f}, {hi:.1f}]")
    if ns.json:
        ns.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
