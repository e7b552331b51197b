"""The library examples of the README and the docs as notebook cells, run twice in a row in one Jupyter kernel (nbclient
and ipykernel, of the test extra): what a newcomer does in a notebook, where a cell runs again in
the same process (its run directory already there, its TD target already registered)."""

import docblocks
import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

pytestmark = pytest.mark.slow  # each example trains: the full tier

# The library examples a notebook runs as they are (the Execution and study fragments go on from
# the first example's `config` into a 4-shard study: the study tests run those).
EXAMPLES = [
    "result = jaxlander.train(config)",
    "import mycustom",
    'run = "runs/policy-example"',
    "def load_numpy_policy(out)",
    "class StopAt(jaxlander.Callback)",
    "register_td_target(",
]
# After the examples: the numpy forward pass of the docs gives load_policy's actions.
CHECK = """
import tempfile
import numpy as np
from jaxlander.api.export import export
out = export(run, Path(tempfile.mkdtemp()) / "agent")
obs = np.random.default_rng(0).normal(size=(64, 4)).astype(np.float32)
assert (load_numpy_policy(out)(obs) == jaxlander.load_policy(out)(obs)).all()
print("numpy policy agrees")
"""


def block(marker: str) -> str:
    return docblocks.block("python", marker)


def test_the_readme_examples_run_twice_in_one_kernel(tmp_path):
    (tmp_path / "mycustom.py").write_text(block("# mycustom.py"))
    cells = [block(m) for m in EXAMPLES] + ["from pathlib import Path\n" + CHECK]
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(c) for c in cells + cells])
    client = nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()  # raises CellExecutionError, with the cell and its traceback, where one fails
    outputs = ["".join(o.get("text", "") for o in cell.outputs if o.get("name") == "stdout") for cell in nb.cells]
    n = len(cells)
    assert outputs[n - 1].strip() == outputs[2 * n - 1].strip() == "numpy policy agrees"
    sign = EXAMPLES.index("import mycustom")
    assert outputs[sign] and outputs[sign] == outputs[n + sign]  # the second run read the first's run back
