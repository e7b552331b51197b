"""What a tune leaves behind, all from its Optuna storage (so a resume writes it again): trials.csv
(each trial's params, state, score, seed, env steps, wall time and evaluations; a shape-grouped
tune's run and a failed trial's error), best.toml (the best trial's config, which `jaxlander train
--config` runs), Optuna's matplotlib plots, and the paragraph that ends the CLI's tune.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

from jaxlander.api.trials import _optuna
from jaxlander.config import Config, members, validate
from jaxlander.config.files import to_toml
from jaxlander.config.space import config_values


def best_config(config: Config, trial, params: tuple = (), groups: list = ()) -> Config:
    """The config of `trial` (a FrozenTrial of the tune of `config`) as one run: its seed, its
    params. groups: a shape-grouped tune's groups (`config` is then its base)."""
    group = next((g for g in groups if g.offset <= trial.number < g.offset + g.size), None)
    member = members(config)[trial.number] if group is None else members(group.config)[trial.number - group.offset]
    return validate(member.replace(**config_values(params, trial.params), max_live=0))


def write_outputs(out: Path, study, config: Config, params: tuple = (), groups: list = ()) -> None:
    """trials.csv, best.toml and the plots, all from the storage (so a resume writes them again).
    groups: a shape-grouped tune's (api/tune.py's Group; `config` is then its base)."""
    optuna = _optuna()
    trials = study.get_trials(deepcopy=False)
    names = list(dict.fromkeys(k for t in trials for k in t.params))
    extra = [k for k in ("run", "error") if any(k in t.user_attrs for t in trials)]  # shape groups' columns
    tmp = out / ".trials.csv.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "trial",
                "state",
                "score",
                *names,
                "seed",
                "env_steps",
                "best_eval_env_steps",
                "wall_s",
                "evaluations",
                *extra,
            ]
        )
        for t in trials:
            a = t.user_attrs
            w.writerow(
                [
                    t.number,
                    t.state.name,
                    "" if t.value is None else repr(t.value),
                    *[t.params.get(n, "") for n in names],
                    a.get("seed", config.seeds[0] + t.number),
                    a.get("env_steps", ""),
                    a.get("best_eval_env_steps", "") or "",
                    a.get("wall_s", ""),
                    len(t.intermediate_values),
                    *[a.get(k, "") for k in extra],
                ]
            )
    os.replace(tmp, out / "trials.csv")
    done = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    if done:
        best = study.best_trial
        text = (
            f"# the best trial of the tune in {out} (trial {best.number}, score {best.value:.6g});\n"
            f"# run it with: jaxlander train --config best.toml\n" + to_toml(best_config(config, best, params, groups))
        )
        (out / "best.toml").write_text(text)
    _plots(out, study, len(done))


def _plots(out: Path, study, completed: int) -> None:
    """Optuna's optimization history and parameter importances (PED-ANOVA: no scikit-learn), as PNGs."""
    optuna = _optuna()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vis = optuna.visualization.matplotlib
    if completed >= 1:
        ax = vis.plot_optimization_history(study)
        ax.figure.savefig(out / "optimization_history.png", dpi=100, bbox_inches="tight")
        plt.close(ax.figure)
    if completed >= 2 and len(study.best_trial.params) >= 1:
        try:
            ev = optuna.importance.PedAnovaImportanceEvaluator()
            ax = vis.plot_param_importances(study, evaluator=ev)
            ax.figure.savefig(out / "param_importances.png", dpi=100, bbox_inches="tight")
            plt.close(ax.figure)
        except (ValueError, RuntimeError, ZeroDivisionError) as exc:  # too few distinct trials, say
            (out / "param_importances.txt").write_text(f"no importances: {exc}\n")


def describe_best(out: Path, study) -> str:
    """One paragraph for the CLI's end: trials by state, the best trial and its params."""
    optuna = _optuna()
    trials = study.get_trials(deepcopy=False)
    counts = {s.name.lower(): sum(t.state == s for t in trials) for s in optuna.trial.TrialState}
    parts = ", ".join(f"{n} {k}" for k, n in counts.items() if n)
    lines = [f"{out}: {len(trials)} trials ({parts})"]
    if any(t.state == optuna.trial.TrialState.COMPLETE for t in trials):
        b = study.best_trial
        lines.append(
            f"best: trial {b.number}, score {b.value:.2f}, "
            + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in b.params.items())
        )
        run = out / b.user_attrs["run"] if b.user_attrs.get("run") else out
        lines.append(
            f"train it: jaxlander train --config {out / 'best.toml'}; its params: jaxlander export {run} "
            f"OUT --agent {b.user_attrs.get('agent', b.number)}"
        )
    return "\n".join(lines)
