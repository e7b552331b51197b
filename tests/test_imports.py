"""Every module of the package imports, in a fresh process (the quick tier's floor: a syntax error or
a broken import anywhere in jaxlander/ fails here, whatever the tier leaves out)."""

import pkgutil
import subprocess
import sys

import jaxlander

MODULES = sorted(m.name for m in pkgutil.walk_packages(jaxlander.__path__, prefix="jaxlander."))


def test_the_package_has_its_modules():
    assert {"jaxlander.cli", "jaxlander.api.training", "jaxlander.learn.agent", "jaxlander.learn.losses"} <= set(
        MODULES
    )


def test_every_module_imports():
    code = "import importlib, sys\nfor m in sys.argv[1:]:\n    importlib.import_module(m)\n"
    proc = subprocess.run([sys.executable, "-c", code, *MODULES], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
