"""The README's callback and TD-target examples run as written (each in a fresh process, since a
registered target stays registered)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # each example trains in a fresh process

README = Path(__file__).parent.parent / "README.md"


def example(marker: str) -> str:
    blocks = [b for b in re.findall(r"```python\n(.*?)```", README.read_text(), re.S) if marker in b]
    assert len(blocks) == 1, marker
    return blocks[0]


@pytest.mark.parametrize("marker", ["class StopAt(jaxlander.Callback)", "register_td_target(", "load_policy(run"])
def test_readme_example_runs(marker, tmp_path):
    proc = subprocess.run([sys.executable, "-c", example(marker)], capture_output=True, text=True, timeout=300,
                          cwd=tmp_path)  # the policy example writes runs/ in its working directory
    assert proc.returncode == 0, proc.stderr[-2000:]
