"""The package's layers (tests/layers.py): the real tree keeps them, and the check fails for each
way of breaking them, shown on small trees written here."""

from pathlib import Path

import pytest
from layers import LAYERS, violations

PACKAGE = Path(__file__).resolve().parent.parent / "jaxlander"


def test_the_package_keeps_its_layers():
    assert violations(PACKAGE) == []


def test_every_subpackage_is_a_layer():
    subpackages = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()}
    modules = {p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__"}
    assert subpackages | modules == set(LAYERS)


def write(root: Path, files: dict) -> Path:
    pkg = root / "jaxlander"
    for name, text in {"__init__.py": "", **files}.items():
        path = pkg / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return pkg


GOOD = {
    "errors.py": "",
    "config/__init__.py": "from jaxlander import errors\n",
    "learn/__init__.py": "",
    "learn/agent.py": "from jaxlander.config import Config\nfrom jaxlander.learn import losses\n",
    "learn/losses.py": "import jaxlander.errors\n",
    "cli/__init__.py": "def main():\n    from jaxlander.learn import agent  # JAX-free boundary\n",
}


def test_a_tree_that_keeps_the_layers_passes(tmp_path):
    assert violations(write(tmp_path, GOOD)) == []


@pytest.mark.parametrize(
    "files, fragment",
    [
        (
            {"config/__init__.py": "from jaxlander.learn import agent\n"},
            "jaxlander.config:1 imports jaxlander.learn.agent: learn is above config",
        ),
        ({"errors.py": "import jaxlander.cli\n"}, "jaxlander.errors:1 imports jaxlander.cli: cli is above errors"),
        (
            {"learn/agent.py": "def f():\n    from jaxlander.learn import losses\n"},
            "jaxlander.learn.agent:2 imports jaxlander.learn.losses inside a function",
        ),
        (
            {"cli/__init__.py": "def main():\n    from jaxlander.learn import agent\n"},
            "jaxlander.cli:2 imports jaxlander.learn.agent inside a function without a one-line reason",
        ),
        (
            {"learn/losses.py": "from jaxlander.learn import agent\n"},
            "import circle: jaxlander.learn.agent -> jaxlander.learn.losses",
        ),
        ({"utils.py": ""}, "jaxlander.utils: in no layer"),
    ],
)
def test_each_way_of_breaking_the_layers_is_named(tmp_path, files, fragment):
    found = violations(write(tmp_path, {**GOOD, **files}))
    assert any(fragment in v for v in found), found


def test_a_relative_import_is_refused(tmp_path):
    with pytest.raises(ValueError, match="relative import"):
        violations(write(tmp_path, {**GOOD, "learn/agent.py": "from . import losses\n"}))
