"""Experiment trackers (`--track tensorboard|wandb`): more sinks of runlog's rows, never a source.

The CSV files stay the source of truth; a tracker gets the same row dicts, through the same
`runlog.Sink` interface, so it cannot disagree with them. Which trackers a run uses is an
operational choice, not a result: it lives in RUN_DIR/tracking.json, outside Config (and its
hash), so `--resume` keeps tracking without the flag.

TensorBoard: one writer per agent in RUN_DIR/tb/<agent label>/ (TensorBoard's runs, so agents
overlay and filter by seed and varied hyperparameters), each column of a row a scalar at the
agent's env step. Written with tensorboardX: the leanest writer of standard event files (numpy and
protobuf, both already here); torch.utils.tensorboard needs torch and tf.summary TensorFlow.
On resume the logs are cut back to the checkpoint, where each agent had `env_steps` steps, and
appended again; each writer starts with `purge_step = env_steps + 1`, so TensorBoard drops the
points written after the checkpoint and the re-logged ones are neither doubled nor missing.

W&B: one run for the whole population (its id kept in tracking.json, resumed by id), keys
prefixed by the agent's label, each with its own `env_steps` step metric. W&B cannot drop logged
points, so on resume rows up to what the run's summary last received are skipped.
"""

from __future__ import annotations

import json
import numbers
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from jaxlander.records import varied_values

TRACKERS = ("tensorboard", "wandb")
SETTINGS_FILE = "tracking.json"
EXTRA = "pip install 'jaxlander[track]'"
_NOT_SERIES = {"agent", "seed", "env_steps"}  # identity and the step, not series


class TrackingError(ValueError):
    """A tracker that cannot be used (an extra not installed, an unknown name); one line."""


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
    return {f"{table}/{k}": float(v) for k, v in row.items()
            if k not in skip and isinstance(v, (numbers.Real, np.number)) and not isinstance(v, bool)}


def open_sinks(tracking: Tracking, run_dir: Path | None, records, columns, resumed: bool) -> list:
    """The sinks of `tracking` for a run directory; `resumed`: continuing from a checkpoint whose
    records are `records` (a fresh start, even of a resumed run, clears earlier tracker output)."""
    if run_dir is None or not tracking.track:
        return []
    check(tracking)
    sinks = []
    if "tensorboard" in tracking.track:
        sinks.append(TensorBoardSink(run_dir / "tb", records, columns, resumed))
    if "wandb" in tracking.track:
        sinks.append(WandbSink(run_dir, tracking, records, columns, resumed))
    return sinks


class TensorBoardSink:
    """Event files in `root/<agent label>/`, one writer per agent, each point at its env step."""

    def __init__(self, root: Path, records, columns, resumed: bool):
        from tensorboardX import SummaryWriter

        if not resumed and root.exists():
            shutil.rmtree(root)  # a run that starts over (no checkpoint yet) starts its series over
        self.columns = list(columns)
        self.writers = {rec.index: SummaryWriter(str(root / label(rec, columns)), flush_secs=10,
                                                 purge_step=rec.env_steps + 1 if resumed else None)
                        for rec in records}

    def write(self, table: str, row: dict) -> None:
        w = self.writers[row["agent"]]
        for tag, value in _series(row, table, self.columns).items():
            w.add_scalar(tag, value, global_step=int(row["env_steps"]))

    def close(self) -> None:
        for w in self.writers.values():
            w.close()


class WandbSink:
    """One W&B run for the population; `<label>/<table>/<column>` against `<label>/<table>/env_steps`."""

    def __init__(self, run_dir: Path, tracking: Tracking, records, columns, resumed: bool):
        import wandb

        config = json.loads((run_dir / "config.json").read_text())
        self.run = wandb.init(project=tracking.wandb_project, entity=tracking.wandb_entity, id=tracking.wandb_id,
                              resume="allow" if tracking.wandb_id else None, dir=str(run_dir),
                              name=run_dir.name, config=config)
        if tracking.wandb_id is None:  # remember the id, so a resume continues this W&B run
            Tracking(**{**asdict(tracking), "wandb_id": self.run.id}).save(run_dir)
        self.columns, self.labels = list(columns), {rec.index: label(rec, columns) for rec in records}
        self.sent = {}  # (label, table) -> (env_steps, episode) last logged before this process
        for name in self.labels.values():
            for table in ("episodes", "metrics", "evals"):
                self.run.define_metric(f"{name}/{table}/*", step_metric=f"{name}/{table}/env_steps")
                if resumed:
                    last = self.run.summary.get(f"{name}/{table}/env_steps")
                    if last is not None:
                        self.sent[name, table] = (last, self.run.summary.get(f"{name}/{table}/episode", 0))

    def write(self, table: str, row: dict) -> None:
        name = self.labels[row["agent"]]
        last = self.sent.get((name, table))
        if last is not None and (row["env_steps"], row.get("episode", 0)) <= last:
            return  # logged before the process that wrote it was stopped
        values = {f"{name}/{k}": v for k, v in _series(row, table, self.columns).items()}
        self.run.log({**values, f"{name}/{table}/env_steps": int(row["env_steps"])})

    def close(self) -> None:
        self.run.finish()
