"""Experiment trackers (`--track tensorboard|wandb`): more sinks of runlog's rows, never a source.

The CSVs stay the source of truth; a tracker gets the same rows through `runlog.Sink`. The choice
lives in RUN_DIR/tracking.json, outside Config, so `--resume` keeps tracking without the flag.
TensorBoard: one tensorboardX writer per agent in RUN_DIR/tb/<agent label>/. On resume each
agent's series as TensorBoard reads them (tracked.tensorboard_steps) are compared with its rows,
and the writer restarts with `purge_step` at the first difference, rewriting from the CSVs, so
every row is one point however the run was killed, at no cost per step or checkpoint
(BENCHMARKS.md, "What reliability costs"). W&B: one run for the population, keys prefixed by the
agent's label; it cannot drop points, so offline a resume logs only the rows the earlier offline
directories lack (tracked.wandb_rows), and online it skips rows up to the summary's last."""

from __future__ import annotations

import collections
import json
import numbers
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from jaxlander.errors import TrackingError
from jaxlander.runtime import runlog, tracked
from jaxlander.runtime.records import varied_values

TRACKERS = ("tensorboard", "wandb")
SETTINGS_FILE = "tracking.json"
EXTRA = "pip install 'jaxlander[track]'"
_NOT_SERIES = {"agent", "seed", "env_steps"}  # identity and the step, not series
_FINISH_S = 60.0  # the longest a closing W&B sink waits for its offline log to be written out


@dataclass(frozen=True)
class Tracking:
    """Which trackers a run feeds and their settings (RUN_DIR/tracking.json)."""

    track: tuple = ()
    wandb_project: str | None = None
    wandb_entity: str | None = None
    wandb_id: str | None = field(default=None)  # set when the W&B run is first created

    def save(self, run_dir: Path) -> None:
        (Path(run_dir) / SETTINGS_FILE).write_text(json.dumps({**asdict(self), "track": list(self.track)}) + "\n")

    @classmethod
    def load(cls, run_dir: Path) -> "Tracking":
        path = Path(run_dir) / SETTINGS_FILE
        if not path.exists():
            return cls()
        d = json.loads(path.read_text())
        return cls(**{**d, "track": tuple(d.get("track", ()))})


def checked(tracking: Tracking | None, run_dir=None) -> Tracking:
    """`tracking` (None: none, or the run's own from `run_dir`, saved there again), after `check`."""
    if tracking is None:
        tracking = Tracking.load(run_dir) if run_dir is not None else Tracking()
    check(tracking)
    if run_dir is not None:
        tracking.save(run_dir)
    return tracking


def check(tracking: Tracking) -> None:
    """Raise TrackingError (one line) for an unknown tracker or a missing extra, before training."""
    for name in tracking.track:
        if name not in TRACKERS:
            raise TrackingError(f"--track must be one of {', '.join(TRACKERS)}, got {name!r}")
        module = {"tensorboard": "tensorboardX", "wandb": "wandb"}[name]
        try:
            __import__(module)
        except ImportError:
            raise TrackingError(f"--track {name} needs {module}: {EXTRA}") from None


def label(rec, columns) -> str:
    """The agent's name in trackers: `agent0-seed3` plus its varied hyperparameters (`-lr=0.001`)."""
    parts = [f"agent{rec.index}", f"seed{rec.seed}"]
    parts += [f"{c}={v}" for c, v in zip(columns, varied_values(rec, columns)) if v != ""]
    return "-".join(parts)


def _series(row: dict, table: str, columns) -> dict:
    """`table/column` -> float for each numeric column of `row` that is a series."""
    skip = _NOT_SERIES | set(columns)
    return {
        f"{table}/{k}": float(v)
        for k, v in row.items()
        if k not in skip and isinstance(v, (numbers.Real, np.number)) and not isinstance(v, bool)
    }


def open_sinks(tracking: Tracking, run_dir: Path | None, records, columns, resumed: bool) -> list:
    """The sinks of `tracking` for a run directory; `resumed`: continuing from a checkpoint whose
    records are `records`, its CSV logs already cut back to it (they are what the trackers must
    hold); a fresh start, even of a resumed run, clears earlier tracker output."""
    if run_dir is None or not tracking.track:
        return []
    check(tracking)
    logged = runlog.read_logs(run_dir) if resumed else None
    sinks = []
    if "tensorboard" in tracking.track:
        sinks.append(TensorBoardSink(run_dir / "tb", records, columns, logged))
    if "wandb" in tracking.track:
        sinks.append(WandbSink(run_dir, tracking, records, columns, logged))
    return sinks


def purge_step(shown: dict, rows: dict, columns) -> int | None:
    """The lowest step from which one agent's series `shown` ({tag: [step, ...]} as TensorBoard
    reads them) differ from its `rows` ({table: [row, ...]}, the CSVs'), None where they agree:
    dropping the points at and after it and writing the rows at and after it again leaves each
    series equal to its rows. Points are compared by step (a value the run logged again would be
    the same, to the CSV's precision)."""
    want = collections.defaultdict(list)
    for table, table_rows in rows.items():
        for row in table_rows:
            for tag in _series(row, table, columns):
                want[tag].append(int(row["env_steps"]))
    first = None
    for tag in set(want) | set(shown):
        a, b = want.get(tag, []), shown.get(tag, [])
        k = 0
        while k < min(len(a), len(b)) and a[k] == b[k]:
            k += 1
        rest = a[k:] + b[k:]  # every point after the common prefix goes, in order or not
        if rest:
            first = min(rest) if first is None else min(first, min(rest))
    return first


class TensorBoardSink:
    """Event files in `root/<agent label>/`, one writer per agent, each point at its env step.
    `logged` (a resume: the CSVs' rows, runlog.read_logs) makes each agent's series equal to its
    rows first (see the module's docstring)."""

    def __init__(self, root: Path, records, columns, logged: dict | None = None):
        from tensorboardX import SummaryWriter

        if logged is None and root.exists():
            shutil.rmtree(root)  # a run that starts over (no checkpoint yet) starts its series over
        self.columns, self.writers = list(columns), {}
        by_agent = collections.defaultdict(lambda: collections.defaultdict(list))
        for table, table_rows in (logged or {}).items():
            for row in table_rows:
                by_agent[row["agent"]][table].append(row)
        for rec in records:
            logdir = root / label(rec, columns)
            if logged is None:
                self.writers[rec.index] = SummaryWriter(str(logdir), flush_secs=10)
                continue
            rows = by_agent[rec.index]
            start = purge_step(tracked.tensorboard_steps(logdir), rows, columns)
            # tensorboardX names a file by the second it opens it: the suffix keeps an earlier one of
            # the same second from being overwritten, and sorts after it (TensorBoard reads in name order).
            suffix = f".{len(list(logdir.glob('*tfevents*'))):04d}"
            self.writers[rec.index] = SummaryWriter(
                str(logdir), flush_secs=10, purge_step=start, filename_suffix=suffix
            )
            for table, table_rows in rows.items() if start is not None else ():
                for row in table_rows:
                    if row["env_steps"] >= start:
                        self.write(table, row)

    def write(self, table: str, row: dict) -> None:
        w = self.writers[row["agent"]]
        for tag, value in _series(row, table, self.columns).items():
            w.add_scalar(tag, value, global_step=int(row["env_steps"]))

    def close(self) -> None:
        for w in self.writers.values():
            w.close()


class WandbSink:
    """One W&B run for the population; `<label>/<table>/<column>` against `<label>/<table>/env_steps`.
    `logged` (a resume: the CSVs' rows) is what the run must hold; offline, the rows its earlier
    offline directories lack are logged first (see the module's docstring)."""

    def __init__(self, run_dir: Path, tracking: Tracking, records, columns, logged: dict | None = None):
        import wandb

        # Read before this process's own offline directory exists.
        held = tracked.wandb_rows(run_dir, tracking.wandb_id) if logged is not None and tracking.wandb_id else []
        config = json.loads((run_dir / "config.json").read_text())
        self.run = wandb.init(
            project=tracking.wandb_project,
            entity=tracking.wandb_entity,
            id=tracking.wandb_id,
            resume="allow" if tracking.wandb_id else None,
            dir=str(run_dir),
            name=run_dir.name,
            config=config,
        )
        if tracking.wandb_id is None:  # remember the id, so a resume continues this W&B run
            Tracking(**{**asdict(tracking), "wandb_id": self.run.id}).save(run_dir)
        self.columns, self.labels = list(columns), {rec.index: label(rec, columns) for rec in records}
        self.sent = {}  # online: (label, table) -> (env_steps, episode) last logged before this process
        # offline: (label, table, env_steps) of the rows not to log again
        self.held = collections.Counter((r.label, r.table, r.env_steps) for r in held if self.run.offline)
        for name in self.labels.values():
            for table in ("episodes", "metrics", "evals"):
                self.run.define_metric(f"{name}/{table}/*", step_metric=f"{name}/{table}/env_steps")
                if logged is not None and not self.run.offline:
                    last = self.run.summary.get(f"{name}/{table}/env_steps")
                    if last is not None:
                        self.sent[name, table] = (last, self.run.summary.get(f"{name}/{table}/episode", 0))
        for table, table_rows in (logged or {}).items() if self.run.offline else ():
            for row in table_rows:
                self.write(table, row)

    def write(self, table: str, row: dict) -> None:
        name = self.labels[row["agent"]]
        key = (name, table, int(row["env_steps"]))
        if self.held[key] > 0:  # an earlier offline directory has it
            self.held[key] -= 1
            return
        last = self.sent.get((name, table))
        if last is not None and (row["env_steps"], row.get("episode", 0)) <= last:
            return  # logged before the process that wrote it was stopped
        values = {f"{name}/{k}": v for k, v in _series(row, table, self.columns).items()}
        self.run.log({**values, f"{name}/{table}/env_steps": int(row["env_steps"])})

    def close(self) -> None:
        log = Path(self.run.dir).parent / f"run-{self.run.id}.wandb"
        self.run.finish()
        # finish() returns before W&B's service has written the log out; a resume in this process reads it.
        deadline = time.monotonic() + _FINISH_S
        while self.run.offline and not tracked.wandb_exited(log) and time.monotonic() < deadline:
            time.sleep(0.05)
