"""A run that cannot fit is refused before anything is allocated (exit 2, one line); one that
barely fits warns; running out mid-run is one line and exit 1; the estimate matches measured peaks."""

import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest
from support import pinned_config

from jaxlander import cli, population
from jaxlander.cli import args as cli_args
from jaxlander.cli import parser
from jaxlander.runtime import checkpoint
from jaxlander.system import memory

TESTS = Path(__file__).parent
LUNAR = dict(obs_dim=8, num_actions=4)


def test_estimate_by_hand():
    cfg = pinned_config(buffer_size=1_000_000, hidden=(128, 128), total_steps=3000)
    one = memory.estimate(cfg, **LUNAR)
    assert one.replay == 1_000_000 * 19 * 4 and one.replay_copies == 2  # one agent: packed copy
    assert one.learner == 5 * (9 * 128 + 129 * 128 + 129 * 4) * 4
    assert one.staging == 3000 * 19 * 4  # only the rows a 3000-step run can fill
    assert one.host == memory.BASELINE_BYTES + 2 * one.replay + one.learner + one.staging and one.device == 0
    eight = memory.estimate(cfg.replace(seeds=tuple(range(8))), **LUNAR)
    assert eight.replay == 8 * one.replay and eight.replay_copies == 1  # vmapped, donated in place
    gpu = memory.estimate(cfg, **LUNAR, resume=True, accelerator=True)
    assert gpu.device == 2 * one.replay + one.learner + one.staging
    assert gpu.host == memory.BASELINE_BYTES + one.staging + one.replay  # a resume loads rows on the host


@pytest.mark.parametrize("dueling, noisy", [(False, False), (True, False), (True, True)])
def test_the_learner_term_counts_what_the_algorithm_builds(dueling, noisy):
    """param_count is the family's declared count (config/families), which must be the size of the
    params its Algorithm initialises: a dueling head's value stream included, and a noisy net's
    scales beside its means."""
    from jaxlander.algorithms import registry

    cfg = pinned_config(hidden=(32, 16), dueling=dueling).replace(noisy=noisy)
    algorithm = registry.build(cfg, LUNAR["obs_dim"], LUNAR["num_actions"])
    shapes = jax.eval_shape(
        lambda k: algorithm.params(algorithm.init(k, algorithm.hparams(cfg))), jax.random.PRNGKey(0)
    )
    built = sum(x.size for x in jax.tree.leaves(shapes))
    assert memory.param_count(cfg, **LUNAR) == built == (9 * 32 + 33 * 16 + 17 * 4 + 17 * dueling) * (1 + noisy)
    assert memory.param_count(cfg.replace(seeds=(0, 1, 2)), **LUNAR) == 3 * built


def test_a_tight_fit_warns_and_a_misfit_names_both_figures_and_the_flag(monkeypatch, capsys):
    cfg = pinned_config(buffer_size=1_000_000)
    need = memory.estimate(cfg, **LUNAR).host
    monkeypatch.setattr(memory, "host_available", lambda: int(need * 1.05))
    memory.check(cfg, **LUNAR)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "warning" in err and "under 10%" in err
    monkeypatch.setattr(memory, "host_available", lambda: need // 2)
    with pytest.raises(
        memory.InsufficientMemory,
        match=r"needs about \S+ (MiB|GB) .* but \S+ (MiB|GB) is available; "
        r"lower --buffer-size",
    ):
        memory.check(cfg, **LUNAR)


def test_oversized_buffer_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli.main(
        ["train", "--preset", "report", "--env-id", "LunarLander-v3", "--buffer-size", "2000000000", "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "--buffer-size 2,000,000,000" in err and "152.0 GB" in err and "available" in err
    assert not out.exists()


@pytest.mark.slow
def test_out_of_memory_mid_run_is_one_line_exit_1_and_keeps_the_checkpoint(tmp_path, capsys, monkeypatch):
    real_step, calls = population.Population.step, []

    def exhausted(self, packed, rows, active):
        calls.append(1)
        if len(calls) == 700:  # after the checkpoints at 250 and 500 env steps
            raise jax.errors.JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 76000000 bytes")
        return real_step(self, packed, rows, active)

    monkeypatch.setattr(population.Population, "step", exhausted)
    run = tmp_path / "run"
    code = cli.main(
        [
            "train",
            "--env-id",
            "CartPole-v1",
            "--preset",
            "report",
            "--buffer-size",
            "5000",
            "--hidden",
            "16",
            "--total-steps",
            "3000",
            "--checkpoint-every",
            "250",
            "--no-progress",
            "--solved-threshold",
            "475",
            "--no-pin-cpu",
            "--out",
            str(run),
        ]
    )  # 475: no preset warning line
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "out of memory" in err and "1 agent with --buffer-size 5,000" in err and "ckpt-000000000500 is kept" in err
    assert checkpoint.load_latest(run).host["records"][0]["env_steps"] == 500


PEAK = """
import re, sys
from jaxlander import cli
if __name__ == "__main__":  # the env worker is spawned: it imports this file as well
    code = cli.main(sys.argv[1:])
    print(re.search(r"VmHWM:\\s+(\\d+) kB", open("/proc/self/status").read()).group(1), code)
"""
REPORT_RUN = [
    "--preset",
    "report",
    "--env-id",
    "LunarLander-v3",
    "--buffer-size",
    "1000000",
    "--total-steps",
    "2000",
    "--eval-episodes",
    "0",
    "--no-progress",
]


@pytest.mark.slow
@pytest.mark.parametrize("seeds", [["0"], ["0-7"]], ids=["report-1-agent", "population-of-8"])
def test_estimate_within_25_percent_of_the_measured_peak_rss(tmp_path, seeds):
    args = ["train", *REPORT_RUN, "--seeds", *seeds, "--learners", "1"]  # one process holds every agent's buffers
    script = tmp_path / "peak.py"
    script.write_text(PEAK)
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(TESTS) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run(
        [sys.executable, str(script), *args, "--out", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    peak_kb, code = p.stdout.split("\n")[-2].split()
    assert code == "0", p.stderr
    peak = int(peak_kb) * 1024
    est = memory.estimate(cli_args.config_from_args(parser.build_parser().parse_args(args)), **LUNAR).host
    print(f"seeds {seeds}: estimate {est / 2**20:.0f} MiB, peak RSS {peak / 2**20:.0f} MiB")
    assert abs(est - peak) / peak <= 0.25
