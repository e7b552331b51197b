"""A study cut into shards: independent populations, each its own run directory, merged at the end.

A shard is a run of the study's config with `agent_subset` set to its agents, so it builds the same
agents as the whole study would, and resume, evaluate and plot work on it as they are. A study OUT:

    config.json      the study's config (all its agents)
    study.json       {"shards": N, "agents": [[study indices of shard 0], ...]} (and a learner "placement")
    shards/<i>/      shard i's run directory
    launch/<i>.jsonl one line per attempt at shard i: host, Ray node, pid, what it resumed from
    launch/<i>.log   shard i's output under the local launcher; the stacks of a stalled attempt;
                     <i>.task.json: a Ray task's start on its node (pid and host), for the watchdog
    episodes.csv, metrics.csv, summary.json   the merged results, once every shard is done

The split is seed-major, into N contiguous runs whose sizes differ by at most one (per program,
config/programs.py); it equals one population only where the program widths match."""

from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

from jaxlander.config import Config, ConfigError, members, validate
from jaxlander.config.programs import label, program_config, programs

STUDY_FILE = "study.json"
# Where a path is almost surely on one machine's own storage (other nodes see another directory).
NODE_LOCAL = ("/tmp", "/var/tmp", "/dev/shm", "/run")


def split(config: Config, n: int) -> list:
    """The study indices of each of `n` shards' agents (seed-major, sizes within one), each sorted.
    Raises ConfigError for n < 1 or more shards than agents."""
    num_seeds, num_agents = len(config.seeds), len(members(config))
    if n < 1:
        raise ConfigError(f"--shards must be >= 1, got {n}")
    if n > num_agents:
        raise ConfigError(
            f"{n} shards of a study of {num_agents} agent{'s' * (num_agents != 1)}: at most "
            f"{num_agents} (one agent each)"
        )
    groups = programs(config)
    if len(groups) == 1:
        return _cut([v * num_seeds + s for s in range(num_seeds) for v in range(num_agents // num_seeds)], n)
    if n < len(groups):
        names = "; ".join(label(config, p) for p in groups)
        raise ConfigError(
            f"{n} shard{'s' * (n != 1)} of a study whose agents train as {len(groups)} programs ({names}): "
            f"at least {len(groups)}, one per program"
        )
    return [
        a
        for p, k in zip(groups, program_shards([len(p.agents) for p in groups], n))
        for a in _cut(_seed_major(p, num_seeds), k)
    ]


def program_shards(sizes: list, n: int) -> list:
    """How many of `n` shards each program of `sizes` agents gets: one each, then one at a time to
    the program with the most agents per shard (the first of equals). This keeps the widest shard
    as narrow as n shards allow, so n = sum(ceil(size / w)) gives each program ceil(size / w)."""
    counts = [1] * len(sizes)
    for _ in range(n - len(sizes)):
        j = max(range(len(sizes)), key=lambda j: (Fraction(sizes[j], counts[j]), -j))
        counts[j] += 1
    return counts


def _seed_major(program, num_seeds: int) -> list:
    return [v * num_seeds + s for s in range(num_seeds) for v in program.variants]


def _cut(order: list, n: int) -> list:
    """`order` cut into n contiguous runs whose sizes differ by at most one (largest first), each sorted."""
    size, extra = divmod(len(order), n)
    cuts = [i * size + min(i, extra) for i in range(n + 1)]
    return [tuple(sorted(order[cuts[i] : cuts[i + 1]])) for i in range(n)]


def parse_shard(text: str) -> tuple:
    """`i/N` as (i, N); ConfigError (one line) unless 0 <= i < N."""
    i, slash, n = str(text).partition("/")
    if not (slash and i.strip().isdigit() and n.strip().isdigit()):
        raise ConfigError(f"--shard takes I/N (shard I of N, counted from 0), got {text!r}")
    i, n = int(i), int(n)
    if not 0 <= i < n:
        raise ConfigError(f"--shard {text}: I must be 0 to N-1 (shards are counted from 0)")
    return i, n


@dataclass(frozen=True)
class Study:
    """A study directory: its config, and the study indices of each shard's agents."""

    out: Path
    config: Config
    agents: tuple  # per shard, the study indices of its agents

    @property
    def n(self) -> int:
        return len(self.agents)

    def shard_dir(self, i: int) -> Path:
        return self.out / "shards" / str(i)

    def shard_config(self, i: int) -> Config:
        """Shard i's config: the study's with its agents (agent_subset), or, where the study's agents
        train as several programs, the config of shard i's program (programs.program_config) with
        its agents' indices there."""
        groups = programs(self.config)
        if len(groups) == 1:
            return self.config.replace(agent_subset=tuple(self.agents[i]))
        group = next(p for p in groups if self.agents[i][0] in p.agents)
        seeds = len(self.config.seeds)
        at = {v * seeds + s: j * seeds + s for j, v in enumerate(group.variants) for s in range(seeds)}
        return program_config(self.config, group).replace(agent_subset=tuple(at[g] for g in self.agents[i]))

    def finished(self, i: int) -> bool:
        return (self.shard_dir(i) / "summary.json").exists()

    def started(self, i: int) -> bool:
        return (self.shard_dir(i) / "config.json").exists()

    def unfinished(self) -> list:
        return [i for i in range(self.n) if not self.finished(i)]


def is_study(path) -> bool:
    return (Path(path) / STUDY_FILE).is_file()


def open_study(out) -> Study:
    """The study in `out`; ConfigError (one line) if `out` is not one."""
    out = Path(out)
    if not is_study(out):
        raise ConfigError(f"{out} is not a sharded study (no {STUDY_FILE}); train one with --shards N")
    try:
        layout = json.loads((out / STUDY_FILE).read_text())
        config = validate(Config.from_dict(json.loads((out / "config.json").read_text())))
        agents = tuple(tuple(int(g) for g in a) for a in layout["agents"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"{out}: {STUDY_FILE} or config.json is unreadable ({' '.join(str(exc).split())})") from None
    return Study(out, config, agents)


def create(out, config: Config, n: int, fresh: bool, placement: dict | None = None) -> Study:
    """Make `out` the study of `config` in `n` shards, or check that it already is that study.

    fresh: `out` must not hold anything yet (--shards N: a second launch on it is refused; it is
    continued with --resume). Otherwise (--shard i/N, run by several processes at once) the first
    writes the study's files, atomically, and the others check that they describe the same study.
    placement: the learner plan of a run cut into learners (system/learners.py), kept in study.json
    for the merged summary.
    """
    out = Path(out)
    if config.agent_subset:
        raise ConfigError("this config is a shard already (it sets agent_subset); shard the study's own config")
    agents = split(config, n)
    if fresh and out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ConfigError(
            f"--out {out} already exists and is not empty; choose a new directory "
            f"(or continue the study with --resume {out})"
        )
    out.mkdir(parents=True, exist_ok=True)
    _write_once(out / "config.json", json.dumps(config.to_dict(), indent=2) + "\n")
    layout = {"shards": n, "agents": [list(a) for a in agents], **({"placement": placement} if placement else {})}
    _write_once(out / STUDY_FILE, json.dumps(layout) + "\n")
    study = open_study(out)
    if study.config != config or study.agents != tuple(agents):
        raise ConfigError(
            f"--out {out} holds another study (its config.json or shard count differs); "
            f"choose a new directory, or give the flags it was started with"
        )
    return study


def _write_once(path: Path, text: str) -> None:
    """Create `path` holding `text` unless it exists; a reader never sees it half written."""
    tmp = path.with_name(f".{path.name}.{socket.gethostname()}.{os.getpid()}.tmp")  # unique across nodes
    tmp.write_text(text)
    try:
        os.link(tmp, path)  # fails if another process made it first
    except FileExistsError:
        pass
    finally:
        tmp.unlink()


def record_attempt(study: Study, i: int, **fields) -> int:
    """Append one line to OUT/launch/<i>.jsonl about this attempt at shard i; returns its number."""
    path = study.out / "launch" / f"{i}.jsonl"
    path.parent.mkdir(exist_ok=True)
    attempt = 1 + (len(path.read_text().splitlines()) if path.exists() else 0)
    line = {
        "attempt": attempt,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        **fields,
    }
    with open(path, "a") as f:
        f.write(json.dumps(line) + "\n")
    return attempt


def task_marker(study: Study, i: int) -> Path:
    """OUT/launch/<i>.task.json: where a Ray task says it has started shard i on its node."""
    return study.out / "launch" / f"{i}.task.json"


def mark_task_start(study: Study, i: int) -> None:
    """Say (task_marker) that this process, a launcher's task, starts shard i now: the watchdog
    counts the compile budget from here (study/watchdog.py), before the shard's first heartbeat."""
    path = task_marker(study, i)
    path.parent.mkdir(exist_ok=True)
    mark = {"pid": os.getpid(), "host": socket.gethostname(), "seq": time.time_ns(), "time": round(time.time(), 3)}
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(mark) + "\n")
    os.replace(tmp, path)  # whole or not at all


def placement(study: Study) -> dict | None:
    """study.json's "placement": the learner plan of a run cut into learners (None for a study of --shards)."""
    return json.loads((study.out / STUDY_FILE).read_text()).get("placement")


def log_path(study: Study, i: int) -> Path:
    """OUT/launch/<i>.log: shard i's output (local launcher) and the stacks of its stalled attempts."""
    return study.out / "launch" / f"{i}.log"


def attempts(study: Study, i: int) -> list:
    """The records of every attempt at shard i (record_attempt), oldest first."""
    path = study.out / "launch" / f"{i}.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def node_local(path) -> str | None:
    """Why `path` looks like storage of the local machine only (other nodes would not see it), or None."""
    p = str(Path(path).resolve())
    for prefix in NODE_LOCAL:
        if p == prefix or p.startswith(prefix + "/"):
            return f"it is under {prefix}"
    return None
