"""What a run writes as it goes: episodes.csv and metrics.csv (the source of truth for resume), the
progress bar, and any further sinks (trackers), all fed the same rows.

A row is a dict of raw values keyed by column name. `RunLog.episode` and `RunLog.metrics` build
the rows once and hand them to every sink; the CSV sink formats them (returns to 3 decimals, loss
and Q to 6 significant digits) and, on resume, first cuts each file back to the byte length its
checkpoint recorded, so rows written after the checkpoint are dropped and appended again.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from pathlib import Path
from typing import Protocol

import numpy as np

from jaxlander.errors import LogError
from jaxlander.runtime.records import varied_values

EPISODE_COLUMNS = ["agent", "seed", "episode", "env_steps", "return", "length", "epsilon", "wall_s"]
METRIC_COLUMNS = ["agent", "seed", "env_steps", "grad_steps", "loss", "q_mean", "epsilon", "env_steps_per_s", "wall_s"]
EVAL_COLUMNS = ["agent", "seed", "env_steps", "episode", "eval_mean", "eval_std", "wall_s"]
LOG_FILES = ("episodes.csv", "metrics.csv")
EVAL_LOG = "evals.csv"  # written by runs that evaluate during training (--eval-every)
_FORMATS = {
    "return": ".3f",
    "epsilon": ".5f",
    "wall_s": ".3f",
    "loss": ".6g",
    "q_mean": ".6g",
    "env_steps_per_s": ".1f",
    "eval_mean": ".3f",
    "eval_std": ".3f",
}


class Sink(Protocol):
    """Receives every row the run logs: `write("episodes" | "metrics", row)`, then `close()`."""

    def write(self, table: str, row: dict) -> None: ...

    def close(self) -> None: ...


class CsvSink:
    """episodes.csv and metrics.csv (and evals.csv if `evals`) in `run_dir`; `offsets` (from a
    checkpoint) resumes them (evals.csv too where the checkpoint has its length)."""

    def __init__(self, run_dir: Path, varied_columns=(), offsets: dict | None = None, evals: bool = False):
        self.files, self.writers, self.columns = {}, {}, {}
        evals = evals or (offsets is not None and EVAL_LOG in offsets)
        names, columns = LOG_FILES + (EVAL_LOG,) * evals, (EPISODE_COLUMNS, METRIC_COLUMNS, EVAL_COLUMNS)
        for name, cols in zip(names, columns):
            path, table = run_dir / name, name.split(".")[0]
            self.columns[table] = cols[:2] + list(varied_columns) + cols[2:]  # varied after agent, seed
            if offsets is not None:
                if not path.exists() or path.stat().st_size < offsets[name]:
                    raise LogError(f"{path} is shorter than at the checkpoint ({offsets[name]} bytes); cannot resume")
                os.truncate(path, offsets[name])
                f = open(path, "a", newline="")
                self.writers[table] = csv.writer(f)
            else:
                f = open(path, "w", newline="")
                self.writers[table] = csv.writer(f)
                self.writers[table].writerow(self.columns[table])
            self.files[name] = f

    def write(self, table: str, row: dict) -> None:
        self.writers[table].writerow([_cell(row[c], _FORMATS.get(c)) for c in self.columns[table]])

    def flush(self) -> None:
        for f in self.files.values():
            f.flush()

    def offsets(self) -> dict:
        """Flush, fsync and return each file's length: what a checkpoint records."""
        out = {}
        for name, f in self.files.items():
            f.flush()
            os.fsync(f.fileno())
            out[name] = f.tell()
        return out

    def close(self) -> None:
        for f in self.files.values():
            f.close()


def _cell(value, fmt):
    return format(float(value), fmt) if fmt is not None else value


def read_logs(run_dir: Path) -> dict:
    """{"episodes" | "metrics" | "evals": [row, ...]} of the CSV logs in `run_dir` as they stand,
    each value an int or a float where it reads as one (as the sinks were given it, to the CSV's
    precision); a table without its file has no rows."""
    out = {}
    for name in LOG_FILES + (EVAL_LOG,):
        path = Path(run_dir) / name
        if path.exists():
            with open(path, newline="") as f:
                out[name.split(".")[0]] = [{k: _number(v) for k, v in row.items()} for row in csv.DictReader(f)]
    return out


def _number(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


PLAIN_EVERY_S = 10.0  # a plain progress line (stderr not a terminal) every this many seconds


def count(n: int) -> str:
    """An env-step count: exact below 1,000 (`4`, not tqdm's `4.00`), then `1.30k`, `20.0k`, `1.00M`."""
    from tqdm import tqdm

    return str(int(n)) if n < 1000 else tqdm.format_sizeof(n)


def in_notebook() -> bool:
    """Whether this process is a Jupyter kernel (tqdm.auto then draws a widget)."""
    try:
        from IPython import get_ipython
    except ImportError:
        return False
    shell = get_ipython()
    return shell is not None and "IPKernelApp" in getattr(shell, "config", {})


class ProgressBar:
    """Progress over every agent's env steps, with one rate (the loop's env steps per second, without
    compiling) and the first agents. On a terminal a tqdm bar, in a notebook tqdm.auto's widget,
    elsewhere (a log file, CI, nohup: stderr is not a terminal) a plain line every PLAIN_EVERY_S
    seconds, never carriage returns.

    When agents stop early (`--stop-when-solved`, `--max-episodes`) the total is unknown: the bar
    then has no total and no ETA (a `609k/3.00M, 37 min` long after most agents stopped misleads),
    and the postfix lists the agents still training, each with its steps to its own `--total-steps`.
    """

    def __init__(
        self,
        total: int | None,
        initial: int,
        by_index: bool,
        each_to: int | None = None,
        plain: bool | None = None,
        stream=None,
    ):
        self.stream = sys.stderr if stream is None else stream
        notebook = in_notebook()
        self.plain = (not notebook and not _isatty(self.stream)) if plain is None else plain
        self.total, self.n, self.t0 = total, initial, time.perf_counter()
        self.by_index, self.each_to, self.last_postfix, self.last_line = by_index, each_to, 0.0, self.t0
        self.bar = None
        if not self.plain:
            if notebook:
                from tqdm.auto import tqdm
            else:
                from tqdm import tqdm
            fmt = (
                "{desc} {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}]"
                if total is not None
                else "{desc} [{elapsed}]"
            )
            self.bar = tqdm(
                total=total,
                initial=initial,
                bar_format=fmt,
                dynamic_ncols=True,
                mininterval=0.5,
                desc=self._counts(),
                file=self.stream,
            )

    @classmethod
    def of(cls, config, num_agents: int, initial: int, by_index: bool, plain: bool | None = None) -> "ProgressBar":
        """The progress of a run of `num_agents` agents of `config`, `initial` env steps done;
        plain: lines instead of a bar (None: when stderr is not a terminal or notebook)."""
        if config.stop_when_solved or config.max_episodes is not None:
            return cls(None, initial, by_index, each_to=config.total_steps, plain=plain)
        return cls(config.total_steps * num_agents, initial, by_index, plain=plain)

    def _counts(self) -> str:
        done = count(self.n) + (f"/{count(self.total)}" if self.total is not None else "")
        return f"train {done} env steps"

    def update(self, steps: int, records, eps_by_agent, rate: float) -> None:
        """Count `steps` more. eps_by_agent: ε by agent (NaN: not in a slot), or a function that
        returns it, called only when the text is redrawn (at most twice a second), not every step."""
        self.n += steps
        now = time.perf_counter()
        if self.bar is not None:
            self.bar.update(steps)
            if now - self.last_postfix > 0.5:
                text = postfix(records, _eps(eps_by_agent), rate, self.by_index, self.each_to)
                self.bar.set_description_str(f"{self._counts()} | {text}", refresh=False)
                self.last_postfix = now
        elif now - self.last_line >= PLAIN_EVERY_S:
            pct = f" ({100 * self.n / self.total:.0f}%)" if self.total else ""
            text = postfix(records, _eps(eps_by_agent), rate, self.by_index, self.each_to)
            print(f"jaxlander: {self._counts()}{pct}, {now - self.t0:.0f} s | {text}", file=self.stream, flush=True)
            self.last_line = now

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _eps(eps_by_agent) -> np.ndarray:
    return eps_by_agent() if callable(eps_by_agent) else eps_by_agent


def _by_agent(num_agents: int, index: list, eps) -> np.ndarray:
    """ε of each agent: the slots' agents (`index`) theirs, NaN for the others."""
    by_agent = np.full(num_agents, np.nan)
    by_agent[index] = eps
    return by_agent


def _isatty(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def postfix(records, eps, rate, by_index: bool, each_to: int | None = None) -> str:
    """`N env steps/s | k/P training | a0: ep .. ε .. m100 .. eval ..` for 8 agents, those training first (eval:
    the latest evaluation during training, once there is one; an agent waiting for a slot under
    --max-live: `a3: waiting`). With `each_to` (the total is unknown), only the agents still
    training, each as `a0: 152k/1.00M ep .. ε ..`."""
    waiting = [r.active and not np.isfinite(eps[r.index]) for r in records]
    parts = [
        f"{rate:,.0f} env steps/s",
        f"{sum(r.active and not w for r, w in zip(records, waiting))}/{len(records)} training",
    ]
    if any(waiting):
        parts[-1] += f", {sum(waiting)} waiting"
    shown = [r for r in records if r.active] if each_to is not None else records
    if len(shown) > 8:  # a wide population (a tune, --max-live): those training in slots, then waiting, then stopped
        shown = sorted(shown, key=lambda r: 2 if not r.active else int(waiting[r.index]))
    for r in shown[:8]:
        m = r.mean100
        name = f"a{r.index}" if by_index else f"s{r.seed}"
        if waiting[r.index]:
            parts.append(f"{name}: waiting")
            continue
        if each_to is not None:
            name += f": {count(r.env_steps)}/{count(each_to)}"
        else:
            name += ":"
        e = eps[r.index]
        part = (
            f"{name} ep {len(r.returns)}"
            + (f" ε {e:.2f}" if np.isfinite(e) else " stopped")
            + (f" m100 {m:.0f}" if m is not None else "")
        )
        parts.append(part + (f" eval {r.eval_mean:.0f}" if r.eval_mean is not None else ""))
    if len(shown) > 8:
        parts.append(f"... {len(shown) - 8} more")
    return " | ".join(parts)


class RunLog:
    """The run's sinks (the CSV files first, where there is a run directory) and its progress bar.
    `columns` are the varied hyperparameters, logged after agent and seed."""

    def __init__(self, csv_sink: CsvSink | None, columns: list, sinks=(), bar: ProgressBar | None = None):
        self.csv, self.columns, self.bar = csv_sink, list(columns), bar
        self.sinks = ([csv_sink] if csv_sink is not None else []) + list(sinks)

    def _agent(self, rec) -> dict:
        return {"agent": rec.index, "seed": rec.seed, **dict(zip(self.columns, varied_values(rec, self.columns)))}

    def episode(self, rec, ep, epsilon: float, wall: float) -> dict:
        """Log records.Episode `ep` of agent record `rec`; returns the row."""
        row = {
            **self._agent(rec),
            "episode": ep.number,
            "env_steps": ep.env_steps,
            "return": ep.ret,
            "length": ep.length,
            "epsilon": epsilon,
            "wall_s": wall,
        }
        for s in self.sinks:
            s.write("episodes", row)
        return row

    def metrics(self, rec, out, p: int, rate: float, wall: float) -> dict:
        """Log the agent in slot `p` of population.Outputs `out` (its latest step); returns the row."""
        row = {
            **self._agent(rec),
            "env_steps": rec.env_steps,
            "grad_steps": int(out["grad_steps"][p]),
            "loss": out["loss"][p],
            "q_mean": out["q_mean"][p],
            "epsilon": out["epsilon"][p],
            "env_steps_per_s": rate,
            "wall_s": wall,
        }
        for s in self.sinks:
            s.write("metrics", row)
        return row

    def evaluation(self, rec, wall: float) -> dict:
        """Log agent record `rec`'s latest evaluation during training; returns the row."""
        row = {
            **self._agent(rec),
            "env_steps": rec.env_steps,
            "episode": len(rec.returns),
            "eval_mean": rec.eval_mean,
            "eval_std": rec.eval_std,
            "wall_s": wall,
        }
        for s in self.sinks:
            s.write("evals", row)
        return row

    def progress(self, steps: int, records, index: list, eps, rate: float) -> None:
        """Advance the progress bar (if any) by `steps`; ε of the slots' agents (`index`)."""
        if self.bar is not None:  # ε by agent made only when the bar redraws its text
            self.bar.update(steps, records, lambda: _by_agent(len(records), index, eps), rate)

    def flush(self) -> None:
        if self.csv is not None:
            self.csv.flush()

    def offsets(self) -> dict:
        return self.csv.offsets() if self.csv is not None else {}

    def close(self) -> None:
        for s in self.sinks:
            s.close()
        if self.bar is not None:
            self.bar.close()


def write_summary(run_dir: Path, summary: dict) -> None:
    """summary.json, atomically (its presence marks the run finished)."""
    tmp = run_dir / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    tmp.replace(run_dir / "summary.json")


def end_line(out, s: dict) -> str:
    """`run: OUT: 20,000 env steps | wall 29.3 s, of it compiling 5.2 s | 683 env steps/s over the
    wall time, 922 training`: each number labelled, both rates (the second leaves out compiling
    and the evaluations, as summary.json's env_steps_per_s does)."""
    wall, steps = s["wall_s"], s["env_steps"]
    compiling = f", of it compiling {s['compile_s']:.1f} s" if s.get("compile_s") is not None else ""
    overall = f"{steps / wall:,.0f} env steps/s over the wall time" if wall else "no wall time"
    training = s.get("env_steps_per_s")
    training = f", {training:,.0f} training (without compiling and evaluation)" if training else ""
    return f"run: {out}: {steps:,} env steps | wall {wall:.1f} s{compiling} | {overall}{training}"


def print_summary(out, s: dict) -> None:
    """The lines `jaxlander train` prints at the end: the run's totals, then one line per agent."""
    print(end_line(out, s))
    for a in s["agents"]:
        solved = (
            f"solved at episode {a['solved_episode']} ({a['solved_env_steps']:,} steps, {a['solved_wall_s']:.1f} s)"
            if a["solved_episode"] is not None
            else "not solved"
        )
        if a.get("diverged_at") is not None:
            solved += f", diverged at env step {a['diverged_at']}"
        ev = f", eval {a['eval_mean']:.1f} ± {a['eval_std']:.1f}" if a["eval_mean"] is not None else ""
        if a.get("eval_params") == "best":
            ev += f" (best params, of env step {a['best_eval_env_steps']:,}; final params {a['final_eval_mean']:.1f})"
        m100 = a["final_mean100"]
        label = " ".join(f"{k}={a[k]}" for k in s["varied"] if a[k] != "")
        print(
            f"  {label + ' ' if label else ''}seed {a['seed']}: {a['episodes']} episodes, "
            f"mean100 {m100 if m100 is None else round(m100, 1)}, {solved}{ev}"
        )
