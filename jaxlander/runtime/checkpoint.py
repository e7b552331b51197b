"""Checkpoints: the whole run state, written atomically, verified on load, the last K kept.

A run directory holds `checkpoints/ckpt-<env steps>/`, each with
  state.npz   every leaf of the stacked AgentState (replay rows only up to the fullest buffer)
  host.npz    the host loop's arrays (current observations, pending actions, ...)
  host.json   the host loop's bookkeeping (episode returns, counters, env snapshots, log offsets)
  meta.json   format version, config and its hash, env spec, leaf names, and a SHA-256 per file
It is written to `.tmp-ckpt-*`, fsynced and renamed into place, so a reader never sees half a
checkpoint; the run's writer removes leftovers, never a reader such as `evaluate`. `load_latest`
verifies every checksum, skips a bad checkpoint with a warning naming it, and raises
CheckpointError when none is usable. A save and a load call `progress` (the heartbeat) as they go.
Not Orbax: it neither verifies checksums on restore nor falls back to an older checkpoint, and
this format is numpy and JSON, readable with numpy alone."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxlander.config import Config, members
from jaxlander.envs.recipe import EnvRecipe
from jaxlander.envs.vector import EnvSpec
from jaxlander.errors import CheckpointError, CheckpointSaveError
from jaxlander.algorithms import registry
from jaxlander.algorithms.protocol import Algorithm
from jaxlander.population.vmapped import Population

# 4: per-agent TD target ids (algorithms.dqn.TD_TARGETS) replaced the Double-DQN flag in the agent state.
# 5: evaluation during training: records gain their evaluations; host.npz the best params and the
# divergence watch (evaluation.Evaluation.host_arrays). meta.json's "td_targets" (added within 5;
# readers before it ignore it) names the registry's targets by id, so a resume maps each agent's
# id to the same target by name, whatever order the targets are registered in now. meta.json's
# "algorithm" (added within 5; absent: "dqn") names the family whose state it holds, and the rest
# of what it holds beyond the leaves comes from that family (protocol.Checkpointing.meta).
FORMAT_VERSION = 5
FILES = ("state.npz", "host.npz", "host.json")
PREFIX = "ckpt-"
TMP_PREFIX = ".tmp-"
RELISTS = 5  # a reader lists the checkpoints again this often when the writer pruned what it read


@dataclass
class Loaded:
    """A verified checkpoint: its directory, config, env spec, population, state and host state."""

    path: Path
    config: Config
    spec: EnvSpec
    population: Population
    state: Any  # the stacked state of the run's algorithm
    host: dict  # host.json
    host_arrays: dict  # host.npz


@dataclass
class HostState:
    """The host loop's state that a checkpoint saves next to the AgentState (host.json + host.npz)."""

    records: list  # records.AgentRecord.to_json() of every agent
    next_log: int
    next_checkpoint: int | None  # None: no periodic checkpoints
    wall_s: float  # wall-clock of the run so far
    compile_s: float | None
    finished: bool  # the loop had ended (only the summary was left to write)
    live: list  # global agent index of each slot
    slot_steps: int  # env steps of each slot
    peak_training: int  # the most agents trained at once so far
    envs: list  # each sub-env's Replayable snapshot
    logs: dict  # byte length of each log file
    checkpoint_every: int | None = None  # the cadence that set next_checkpoint (None: before it was kept)
    arrays: dict = field(default_factory=dict)  # slots.Slots.host_arrays()
    trials: dict | None = None  # a tune's trials (api/tune.py: each started agent's trial and params)

    def to_json(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k != "arrays"}

    @classmethod
    def of(cls, loaded: "Loaded") -> "HostState":
        h = dict(loaded.host)
        h.setdefault("slot_steps", max((r["env_steps"] for r in h["records"]), default=0))
        h.setdefault("peak_training", 0)
        h.setdefault("checkpoint_every", None)
        h.setdefault("trials", None)
        return cls(**{k: h[k] for k in cls.__dataclass_fields__ if k != "arrays"}, arrays=loaded.host_arrays)


def config_hash(config: Config) -> str:
    return hashlib.sha256(json.dumps(config.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


def _leaf_names(tree) -> list[str]:
    return [jax.tree_util.keystr(path) for path, _ in jax.tree_util.tree_flatten_with_path(tree)[0]]


def _sha256(path: Path, progress=None) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            h.update(chunk)
            if progress is not None:
                progress()
    return h.hexdigest()


class _Progressing:
    """A file whose reads and writes call progress() (the run's heartbeat): numpy writes an .npz
    entry in chunks of 16 MiB and reads it in chunks too, so a save or load of a big state beats
    as it goes instead of going silent for minutes (8 agents' full 1M-row buffers, 610 MB: 38 s to
    save and 98 s to load at load average 19 on 2 cores). Everything else goes to the file."""

    def __init__(self, f, progress):
        self._f, self._progress = f, progress

    def write(self, data):
        self._progress()
        return self._f.write(data)

    def read(self, *args):
        self._progress()
        return self._f.read(*args)

    def __getattr__(self, name):
        return getattr(self._f, name)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _progressing(f, progress):
    return f if progress is None else _Progressing(f, progress)


def _write(path: Path, write) -> None:
    with open(path, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())


def checkpoints(run_dir: Path, clean: bool = False) -> list[Path]:
    """The run's checkpoint directories, newest first; `clean` first removes leftovers of an
    interrupted save."""
    root = Path(run_dir) / "checkpoints"
    if clean:
        _remove_leftovers(root)
    if not root.is_dir():
        return []
    return sorted(
        (p for p in root.iterdir() if p.is_dir() and p.name.startswith(PREFIX)), key=lambda p: p.name, reverse=True
    )


def _remove_leftovers(root: Path) -> None:
    if root.is_dir():
        for p in root.iterdir():
            if p.name.startswith(TMP_PREFIX):
                shutil.rmtree(p, ignore_errors=True)


def _algorithm(config: Config, spec: EnvSpec) -> Algorithm:
    return registry.build(config, spec.obs_dim, spec.num_actions)


def save_run(run_dir, state, config: Config, spec: EnvSpec, host: HostState, keep: int, warn, progress=None):
    """`save` of a training run's state at its slot step, unless a parameter is not finite (then
    the previous checkpoint is kept, `warn` says so, and None is returned). progress(): called as
    the files are written and checksummed (the run's heartbeat)."""
    learner = jax.device_get(_algorithm(config, spec).checkpoint.learned(state))
    if not all(np.isfinite(x).all() for x in jax.tree.leaves(learner) if np.issubdtype(x.dtype, np.floating)):
        warn(
            f"not saving the checkpoint at env step {host.slot_steps}: an agent's parameters are not finite; "
            f"the previous checkpoint is kept"
        )
        return None
    return save(
        run_dir, state, config, spec, host.to_json(), host.arrays, host.slot_steps, keep=keep, progress=progress
    )


def _meta(config: Config, spec: EnvSpec, state, algorithm, step: int, sha256: dict) -> dict:
    """A checkpoint's meta.json: its format, step, config, env, leaf names, family and checksums."""
    return {
        "format_version": FORMAT_VERSION,
        "step": step,
        "config": config.to_dict(),
        "config_hash": config_hash(config),
        "env": {
            "env_id": spec.env_id,
            "obs_dim": spec.obs_dim,
            "num_actions": spec.num_actions,
            "action_start": spec.action_start,
        },
        "leaves": _leaf_names(state),
        "algorithm": algorithm.family,
        **algorithm.checkpoint.meta(state),  # the DQN family: td_targets, buffer_capacity
        "sha256": sha256,
    }


def save(
    run_dir,
    state,
    config: Config,
    spec: EnvSpec,
    host: dict,
    host_arrays: dict,
    step: int,
    keep: int,
    progress=None,
) -> Path:
    """Write a checkpoint named by `step` into `run_dir/checkpoints`; keep the newest `keep`.

    Raises CheckpointSaveError (the temporary directory removed, older checkpoints untouched) if
    anything cannot be written.
    """
    root = Path(run_dir) / "checkpoints"
    name = f"{PREFIX}{step:012d}"
    tmp = root / f"{TMP_PREFIX}{name}"
    try:
        root.mkdir(parents=True, exist_ok=True)
        _remove_leftovers(root)
        tmp.mkdir()
        algorithm = _algorithm(config, spec)
        beat = progress or (lambda: None)
        trimmed = algorithm.checkpoint.trim(state)
        leaves = [(beat(), np.asarray(jax.device_get(x)))[1] for x in jax.tree.leaves(trimmed)]  # leaf by leaf, beating
        arrays = {f"{i:04d}": x for i, x in enumerate(leaves)}
        _write(tmp / "state.npz", lambda f: np.savez(_progressing(f, progress), **arrays))
        _write(tmp / "host.npz", lambda f: np.savez(_progressing(f, progress), **host_arrays))
        _write(tmp / "host.json", lambda f: f.write(json.dumps(host).encode()))
        meta = _meta(config, spec, state, algorithm, step, {f: _sha256(tmp / f, progress) for f in FILES})
        _write(tmp / "meta.json", lambda f: f.write(json.dumps(meta, indent=1).encode()))
        _fsync_dir(tmp)
        final = root / name
        if final.exists():  # the same step saved again (a final save right after a periodic one)
            shutil.rmtree(final)
        os.rename(tmp, final)
        _fsync_dir(root)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        reason = "disk full" if exc.errno == errno.ENOSPC else (exc.strerror or str(exc))
        raise CheckpointSaveError(
            f"could not save checkpoint {root / name} ({reason}); the previous checkpoints are intact"
        ) from None
    for old in checkpoints(run_dir)[keep:]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def _verify(path: Path, progress=None) -> dict:
    """meta.json of checkpoint `path` if every file is there and matches its checksum."""
    try:
        meta = json.loads((path / "meta.json").read_text())
    except FileNotFoundError:
        raise CheckpointError("meta.json is missing") from None
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"meta.json is unreadable ({' '.join(str(exc).split())})") from None
    version = meta.get("format_version") if isinstance(meta, dict) else None
    if not isinstance(version, int):
        raise CheckpointError("meta.json has no format version")
    if version > FORMAT_VERSION:
        raise CheckpointError(f"format version {version} is from a newer jaxlander (this one reads {FORMAT_VERSION})")
    if version < FORMAT_VERSION:
        raise CheckpointError(f"format version {version} is older than this jaxlander reads ({FORMAT_VERSION})")
    for f in FILES:
        if not (path / f).exists():
            raise CheckpointError(f"{f} is missing")
        if _sha256(path / f, progress) != meta["sha256"].get(f):
            raise CheckpointError(f"{f} does not match its checksum (truncated or corrupted)")
    return meta


def _read(path: Path, meta: dict, progress=None) -> Loaded:
    config = Config.from_dict(meta["config"])
    spec = EnvSpec(**meta["env"], recipe=EnvRecipe.of(config))  # the env is rebuilt from the config's recipe
    agents = members(config)
    algorithm = _algorithm(config, spec)
    saved_family = meta.get("algorithm", "dqn")  # checkpoints from before the algorithm protocol: DQN's
    if saved_family != algorithm.family:
        raise CheckpointError(
            f"its agents are of algorithm family {saved_family}, its config trains {algorithm.family}"
        )
    population = Population(algorithm, len(agents))
    template = jax.eval_shape(lambda: population.init_members(agents))
    names = _leaf_names(template)
    if names != meta["leaves"]:
        raise CheckpointError("its agent state layout differs from this jaxlander's")
    with open(path / "state.npz", "rb") as f, np.load(_progressing(f, progress)) as data:
        stored = jax.tree.unflatten(jax.tree.structure(template), [data[f"{i:04d}"] for i in range(len(names))])
    beat = progress or (lambda: None)
    beat()
    try:
        stored = population.algorithm.checkpoint.untrim(stored)
    except ValueError as exc:
        raise CheckpointError(f"its replay buffer does not fit: {exc}") from None
    for name, got, want in zip(names, jax.tree.leaves(stored), jax.tree.leaves(template)):
        if got.shape != want.shape or got.dtype != want.dtype:
            raise CheckpointError(f"leaf {name} is {got.dtype}{got.shape}, expected {want.dtype}{want.shape}")
    stored = population.algorithm.checkpoint.restore(stored, meta)  # registry ids by name, as saved
    state = jax.tree.map(lambda x: (beat(), jax.numpy.asarray(x))[1], stored)  # leaf by leaf, beating
    host = json.loads((path / "host.json").read_text())
    with np.load(path / "host.npz") as data:
        host_arrays = {k: data[k] for k in data.files}
    return Loaded(path, config, spec, population, state, host, host_arrays)


def load(path, progress=None) -> Loaded:
    """Read and verify one checkpoint directory; CheckpointError says what is wrong with it.
    progress(): called as its files are checksummed and read (the run's heartbeat)."""
    path = Path(path)
    try:
        return _read(path, _verify(path, progress), progress)
    except CheckpointError as exc:
        raise CheckpointError(f"checkpoint {path}: {exc}") from None
    except (OSError, ValueError, KeyError) as exc:
        raise CheckpointError(f"checkpoint {path}: unreadable ({' '.join(str(exc).split())})") from None


def load_latest(run_dir, warn=None, progress=None) -> Loaded:
    """The newest checkpoint of `run_dir` that verifies. Each bad one is reported through `warn`
    (default: a line on stderr) and skipped; none usable is a CheckpointError. progress(): `load`'s.

    A reader may run while the run trains (`evaluate`): a checkpoint the writer prunes while it is
    being read is not bad, only gone, so it is skipped silently and the directory listed again."""
    warn = warn or (lambda msg: print(f"jaxlander: warning: {msg}", file=sys.stderr))
    for _ in range(RELISTS):
        found = checkpoints(run_dir)
        if not found:
            raise CheckpointError(f"no checkpoint in {run_dir}: is it a jaxlander run directory?")
        problems, pruned = [], False
        for i, path in enumerate(found):
            try:
                return load(path, progress)
            except CheckpointError as exc:
                if not path.exists():  # removed by the run's writer (keep-last-K) while we read it
                    pruned = True
                    continue
                problems.append(str(exc))
                nxt = f"falling back to {found[i + 1].name}" if i + 1 < len(found) else "no older checkpoint left"
                warn(f"{exc}; {nxt}")
        if not pruned:
            break
    raise CheckpointError(f"no usable checkpoint in {run_dir}: {'; '.join(problems) or 'each was removed while read'}")
