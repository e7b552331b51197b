"""The report's study on several CPU kinds, side by side: which verdicts hold across numerics.

    python experiments/report_kinds.py experiments/results/report experiments/results/report/epyc \
        --out experiments/results/report/kinds.md

Each folder holds a `reproduce_report.py` results.json (its "machine" names the CPU). Agents train
bit for bit alike within a CPU kind and part after a few episodes across kinds (AVX-512 against
AVX2 rounds differently), so two kinds on the same seeds are one set of seeds under two numerics,
not twice the seeds. Writes a markdown page (per configuration and per claim, each kind's figure)
and the same as JSON beside it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def load(folder: Path) -> dict:
    path = folder / "results.json"
    if not path.exists():
        sys.exit(f"report_kinds: no results.json in {folder} (run experiments/reproduce_report.py --out {folder})")
    r = json.loads(path.read_text())
    if not r.get("machine"):
        sys.exit(f"report_kinds: {path} names no machine (redo it: reproduce_report.py --analyze-only --machine ...)")
    return r


def kind(r: dict) -> str:
    m = r["machine"]
    return f"{m['cpu']} ({'AVX-512' if m['avx512'] else 'AVX2'})"


def ci(x, spec=".0f") -> str:
    return f"{x[0]:{spec}} [{x[1]:{spec}}, {x[2]:{spec}}]"


def moved(a: dict, b: dict) -> list[str]:
    """How each interval behind a verdict moved from kind a to kind b (both ends, signed)."""
    out = []
    for name, (lo, hi) in a.get("cis", {}).items():
        if name in b.get("cis", {}):
            lo2, hi2 = b["cis"][name]
            f = "+.1f" if "difference" in name else ".1f"  # a difference's sign says which is larger
            out.append(
                f"{name} [{lo:{f}}, {hi:{f}}] → [{lo2:{f}}, {hi2:{f}}] (ends moved {lo2 - lo:+.1f}, {hi2 - hi:+.1f})"
            )
    return out


def compare(results: list[dict]) -> dict:
    kinds = [kind(r) for r in results]
    seeds = {tuple(c["seeds"]) for r in results for c in r["configs"].values()}
    configs = [lab for lab in results[0]["configs"] if all(lab in r["configs"] for r in results)]
    rows = []
    for lab in configs:
        cells = [r["configs"][lab] for r in results]
        rows.append(
            {
                "config": lab,
                "solved": [f"{c['solved']}/{c['n']}" for c in cells],
                "episodes_iqm": [c["episodes_iqm"] for c in cells],
                "eval_iqm": [c["eval_iqm"] for c in cells],
            }
        )
    claims = []
    for i, v in enumerate(results[0]["verdicts"]):
        others = [r["verdicts"][i] for r in results]
        assert all(o["claim"] == v["claim"] for o in others), "the studies judge different claims"
        verdicts = [o["verdict"] for o in others]
        claims.append(
            {
                "claim": v["claim"],
                "verdicts": verdicts,
                "agree": len(set(verdicts)) == 1,
                "moved": moved(others[0], others[-1]),
            }
        )
    return {"kinds": kinds, "seeds": [list(s) for s in sorted(seeds)], "configs": rows, "claims": claims}


def markdown(cmp: dict) -> str:
    kinds = cmp["kinds"]
    same_seeds = len(cmp["seeds"]) == 1
    lines = [
        "# The report's study on two CPU kinds",
        "",
        f"The same configurations and seeds ({_span(cmp['seeds'][0]) if same_seeds else 'seed sets differ'}), "
        f"trained on: {'; '.join(kinds)}. The agents part after a few episodes, since each kind rounds its floats "
        "its own way, so the kinds are "
        + ("one set of seeds under two numerics, not twice the seeds." if same_seeds else "separate samples."),
        "",
        "| configuration | solved | episodes to solve IQM [95% CI] | greedy eval IQM [95% CI] |",
        "| --- | --- | --- | --- |",
    ]
    for row in cmp["configs"]:
        lines.append(
            f"| {row['config']} | {' / '.join(row['solved'])} | "
            f"{' / '.join(ci(x) for x in row['episodes_iqm'])} | {' / '.join(ci(x, '.1f') for x in row['eval_iqm'])} |"
        )
    lines += ["", f"Each cell: {' / '.join(kinds)}.", "", "## The report's claims on each kind", ""]
    lines += ["| claim | " + " | ".join(kinds) + " | holds across kinds |", "| --- |" + " --- |" * (len(kinds) + 1)]
    for c in cmp["claims"]:
        lines.append(f"| {c['claim']} | " + " | ".join(c["verdicts"]) + f" | {'yes' if c['agree'] else 'no'} |")
    lines += ["", "How the intervals behind each verdict moved, from the first kind to the second:", ""]
    for c in cmp["claims"]:
        same = "same verdict" if c["agree"] else "the verdict differs"
        lines.append(f"- *{c['claim']}* ({same}): " + "; ".join(c["moved"]) + ".")
    agree = [c for c in cmp["claims"] if c["agree"]]
    lines += [
        "",
        f"{len(agree)} of {len(cmp['claims'])} verdicts are the same on both kinds"
        + (": " + ", ".join(f"*{c['claim']}* ({c['verdicts'][0]})" for c in agree) + "." if agree else "."),
    ]
    return "\n".join(lines) + "\n"


def _span(seeds: list) -> str:
    run = seeds == list(range(seeds[0], seeds[-1] + 1))
    return "seeds " + (f"{seeds[0]}-{seeds[-1]}" if run else ", ".join(map(str, seeds)))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+", type=Path, help="reproduce_report.py result folders, one per CPU kind")
    ap.add_argument("--out", type=Path, required=True, help="the markdown page to write (its .json beside it)")
    args = ap.parse_args(argv)
    if len(args.folders) < 2:
        ap.error("give at least two result folders")
    cmp = compare([load(f) for f in args.folders])
    args.out.write_text(markdown(cmp))
    args.out.with_suffix(".json").write_text(json.dumps(cmp, indent=2) + "\n")
    print(args.out.read_text())
    return cmp


if __name__ == "__main__":
    main()
