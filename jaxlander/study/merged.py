"""Merge a finished study's shards into OUT's own episodes.csv, metrics.csv, evals.csv (where the
shards evaluated during training) and summary.json.

The merged files have a single run's format, each agent under its study index (shards.py), so
`plot`, `evaluate` and experiments/ read a study as a run. Rows are ordered by agent, each agent's
in its logging order, cells copied as written; files are written atomically, summary.json last
(its presence marks the study done). The summary adds the shards' env_steps, peak_training_agents
and env_workers. Timings come from each shard's clock, laid out as the local launcher runs them:
lanes of `at_once` shards side by side, each lane's shards one after another; `wall_s` is the
longest lane's, `compile_s` that lane's compiling, `env_steps_per_s` the lanes' rates added.

The shards of several programs (config/programs.py) log their own varied columns; the merged
files have the study's, each cell a shard lacks taken from the agent's config."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

from jaxlander.config import members, relevant, varied
from jaxlander.config.programs import programs
from jaxlander.errors import MergeError
from jaxlander.runtime.runlog import EVAL_LOG, LOG_FILES, write_summary
from jaxlander.runtime.shards import Study, open_study, placement

ADDED = ("env_steps", "peak_training_agents", "env_workers")
PER_SHARD = (
    "wall_s",
    "compile_s",
    "env_steps",
    "env_steps_per_s",
    "peak_training_agents",
    "devices",
    "env_workers",
    "cores",
    "placement",
)


def merge(out) -> dict:
    """Write OUT's merged logs and summary.json from its finished shards; returns the summary."""
    study = open_study(out)
    missing = study.unfinished()
    if missing:
        raise MergeError(
            f"{study.out}: shard{'s' * (len(missing) > 1)} {', '.join(map(str, missing))} of {study.n} "
            f"{'are' if len(missing) > 1 else 'is'} not finished; continue with: "
            f"jaxlander train --resume {study.out}"
        )
    evals = (EVAL_LOG,) if (study.shard_dir(0) / EVAL_LOG).exists() else ()  # every shard has one, or none
    for name in LOG_FILES + evals:
        _merge_csv(study, name)
    summaries = [json.loads((study.shard_dir(i) / "summary.json").read_text()) for i in range(study.n)]
    merged = merged_summary(study, summaries)
    write_summary(study.out, merged)
    return merged


def _study_columns(study: Study) -> list | None:
    """The study's varied columns where its shards may log others (its agents train as several
    programs); None where every shard logs the study's own."""
    return varied(study.config) if len(programs(study.config)) > 1 else None


def _cell(member, field: str):
    """An agent's value of a varied field, as a single run logs it (empty where it has no effect)."""
    return getattr(member, field) if relevant(member, field) else ""


def _merge_csv(study: Study, name: str) -> None:
    header, rows, columns = None, [], _study_columns(study)
    for i in range(study.n):
        with open(study.shard_dir(i) / name, newline="") as f:
            reader = csv.reader(f)
            head = next(reader)
            if columns is not None:  # the shard's own varied columns, then the study's in their place
                own, shard_head = varied(study.shard_config(i)), head
                head = head[:2] + columns + head[2 + len(own) :]
            if header not in (None, head):
                raise MergeError(f"{study.shard_dir(i) / name} has other columns than shard 0's: {head} vs {header}")
            header, col = head, head.index("agent")
            if columns is not None:
                rows += _relabelled(study, i, shard_head, reader, header)
                continue
            for row in reader:
                row[col] = str(study.agents[i][int(row[col])])
                rows.append(row)
    rows.sort(key=lambda r: int(r[col]))  # stable: each agent's rows keep their order
    tmp = study.out / f".{name}.tmp"
    with open(tmp, "w", newline="") as f:  # csv.writer's defaults, as runlog.CsvSink writes
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)
    os.replace(tmp, study.out / name)


def _relabelled(study: Study, i: int, head: list, reader, header: list) -> list:
    """Shard i's rows under `header` (the study's columns), each under its study agent index."""
    every, out = members(study.config), []
    for row in reader:
        cells = dict(zip(head, row))
        g = study.agents[i][int(cells["agent"])]
        cells["agent"] = str(g)
        out.append([cells[c] if c in cells else str(_cell(every[g], c)) for c in header])
    return out


def merged_summary(study: Study, summaries: list) -> dict:
    """One summary in a single run's format from the shards' (`summaries[i]`: shard i's)."""
    agents = [{**a, "agent": study.agents[i][a["agent"]]} for i, s in enumerate(summaries) for a in s["agents"]]
    columns = _study_columns(study)
    if columns is not None:  # each agent's varied values under the study's columns, after agent and seed
        every = members(study.config)
        agents = [
            {
                "agent": a["agent"],
                "seed": a["seed"],
                **{c: a[c] if c in a else _cell(every[a["agent"]], c) for c in columns},
                **{k: v for k, v in a.items() if k not in ("agent", "seed") and k not in columns},
            }
            for a in agents
        ]
    first = summaries[0]
    merged = {**first, **{k: _added([s.get(k) for s in summaries]) for k in ADDED if k in first}}
    plan = placement(study)
    merged.update(timings(summaries, plan["at_once"] if plan is not None else study.n))
    if isinstance(first.get("devices"), dict):
        kinds = sorted({s["devices"]["kind"] for s in summaries})
        merged["devices"] = {
            **first["devices"],
            "count": sum(s["devices"]["count"] for s in summaries),
            "kind": ", ".join(kinds),
        }
    merged["cores"] = None  # per shard, below
    merged["agents"] = sorted(agents, key=lambda a: a["agent"])
    if columns is not None:
        merged["varied"] = columns
    placed = _placement(plan, summaries)
    if placed:
        merged["placement"] = placed
    else:
        merged.pop("placement", None)
    merged["shards"] = [
        {"shard": i, "agents": list(study.agents[i]), **{k: s.get(k) for k in PER_SHARD}}
        for i, s in enumerate(summaries)
    ]
    return merged


def _placement(plan: dict | None, summaries: list) -> dict:
    """The study's placement: the learner plan of a run cut into learners (study/learners.py), with
    the shards' env worker choice where every shard made the same (each shard's is under "shards")."""
    out = dict(plan or {})
    choices = [(s.get("placement") or {}).get("env_worker") for s in summaries]
    if choices[0] is not None and all(c == choices[0] for c in choices):
        out["env_worker"] = choices[0]
    return out


def timings(summaries: list, at_once: int) -> dict:
    """The run's wall_s, compile_s and env_steps_per_s from its shards' summaries (`summaries[i]`:
    shard i's), `at_once` of them run side by side (the module's docstring says how)."""
    ends = [0.0] * max(1, min(at_once, len(summaries)))  # each lane's wall time so far
    lanes = [[] for _ in ends]
    for s in summaries:  # each shard, in order, to the lane that frees first (as local.run_local starts them)
        j = ends.index(min(ends))
        ends[j] += s["wall_s"]
        lanes[j].append(s)
    longest = lanes[ends.index(max(ends))]
    rates = [r for r in map(_lane_rate, lanes) if r is not None]
    return {
        "wall_s": max(ends),
        "compile_s": _added([s.get("compile_s") for s in longest]),
        "env_steps_per_s": sum(rates) if rates else None,
    }


def _lane_rate(lane: list) -> float | None:
    """The env steps per second of training of shards run one after another (each timed by its rate)."""
    timed = [(s["env_steps"], s["env_steps_per_s"]) for s in lane if s.get("env_steps_per_s") and s["env_steps"]]
    return sum(e for e, _ in timed) / sum(e / r for e, r in timed) if timed else None


def _added(values):
    present = [v for v in values if v is not None]
    return sum(present) if present else None


def is_merged(out) -> bool:
    return (Path(out) / "summary.json").exists()
