"""`jaxlander bench`: its flags and its command (api/bench.py measures; docs/guide/bench.md reads it).

The parser is JAX-free, like every flag of the CLI; the command imports the measurements (and so
JAX) when it runs.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import fields

from jaxlander.errors import UsageError

PRESETS = ("report", "fast")
SIZE_FLAGS = {  # Sizes field -> help
    "steps": "env steps per agent of each end-to-end run of a preset",
    "repeats": "repeats of each preset's measurements (their medians are shown)",
    "calls": "device calls per repeat of the learner, act and device-only rates",
    "population_steps": "env steps per agent of each population run",
    "compile_steps": "env steps of each compile-time run",
}


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def add_parser(sub) -> None:
    """`jaxlander bench [--quick] [--json PATH] [--presets ...] [--agents ...] [size flags]`."""
    be = sub.add_parser(
        "bench",
        help="measure the local machine's training speed against its ceilings",
        description="Measure env-only, learner and device-only rates, the serial and overlapped "
        "ceilings, end to end, population scaling and compile time on the local machine, and print "
        "each rate as a fraction of its ceiling (docs: guide/bench).",
    )
    be.add_argument("--quick", action="store_true", help="short measurements (under 2 minutes on 2 cores)")
    be.add_argument("--json", default=None, metavar="PATH", help="also write every measurement to PATH as JSON")
    be.add_argument("--presets", nargs="+", choices=PRESETS, default=list(PRESETS), help="presets to measure")
    be.add_argument(
        "--agents",
        nargs="+",
        type=_positive,
        default=[1, 2, 4, 8],
        metavar="P",
        help="population sizes to scale over (default 1 2 4 8)",
    )
    for name, text in SIZE_FLAGS.items():
        be.add_argument("--" + name.replace("_", "-"), type=_positive, default=None, metavar="N", help=text)


def sizes_of(ns, quick, default):
    """The Sizes of a parsed `jaxlander bench`: --quick's or the default's, each size flag given overriding."""
    base = quick if ns.quick else default
    given = {f.name: getattr(ns, f.name) for f in fields(base) if getattr(ns, f.name) is not None}
    return type(base)(**{**{f.name: getattr(base, f.name) for f in fields(base)}, **given})


def command(ns) -> int:
    """Run the bench, print its tables, and write its JSON where --json says."""
    if ns.json is not None:
        parent = os.path.dirname(os.path.abspath(ns.json))
        if not os.path.isdir(parent):
            raise UsageError(f"--json {ns.json}: the directory {parent} does not exist")
    from jaxlander.api import bench  # imports JAX: after the flags are checked

    machine = bench.prepare()
    record = bench.run(machine, ns.presets, ns.agents, sizes_of(ns, bench.QUICK, bench.DEFAULT), log=_log)
    print(bench.table(record))
    if ns.json is not None:
        with open(ns.json, "w") as f:
            f.write(json.dumps(record, indent=2) + "\n")
        print(f"wrote {ns.json}")
    return 0


def _log(text: str) -> None:
    print(f"jaxlander bench: {text}", flush=True)
