"""The library examples of the README and the docs run as written (each in a fresh process, since a
registered target stays registered); tests/docblocks.py finds each block by a marker it holds."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from docblocks import block

pytestmark = pytest.mark.slow  # each example trains in a fresh process


def example(marker: str) -> str:
    return block("python", marker)


@pytest.mark.parametrize("marker", ["class StopAt(jaxlander.Callback)", "register_td_target(", "load_policy(run"])
def test_readme_example_runs(marker, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-c", example(marker)], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )  # the policy example writes runs/ in its working directory
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_your_own_environment_runs_as_written(tmp_path):
    """The section's module, its commands (with the `jaxlander` script, whose sys.path lacks the
    working directory) and its library example, twice (a notebook cell run again)."""
    (tmp_path / "mycustom.py").write_text(block("python", "# mycustom.py"))
    bin_dir = Path(sys.executable).parent
    if not (bin_dir / "jaxlander").is_file():
        pytest.skip("no jaxlander console script next to this Python (pip install -e .)")
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}")
    for line in block("bash", "--env-import mycustom").strip().splitlines():
        proc = subprocess.run(line, shell=True, capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
        assert proc.returncode == 0, (line, proc.stderr[-2000:])
    assert json.loads((tmp_path / "runs/sign/config.json").read_text())["env_kwargs"] == {"length": 20}
    code = block("python", "import mycustom")
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr[-2000:]
        mean = float(proc.stdout.splitlines()[0])
        assert 0 <= mean <= 15


def test_the_callback_example_logs_and_the_policy_example_runs_twice(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-c", example("class StopAt(jaxlander.Callback)")],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.count("[(0, ") >= 1  # on_log fired: a log point printed before the agents stopped
    for _ in range(2):  # a notebook cell run again: exist_ok=True reads the finished run back
        proc = subprocess.run(
            [sys.executable, "-c", example("load_policy(run")],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=tmp_path,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
