"""The house limits: functions of at most 60 lines, classes of 200, modules of 400 (jaxlander/ only,
docstrings and comments included). The modules, classes and functions over them today are listed
with their size: none may grow, a new one may not join, and one cut back within its limit leaves
the list (so the list only shrinks)."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "jaxlander"
LIMITS = {"function": 60, "class": 200, "module": 400}
# What is over today, with its size in lines: the next cuts.
OVER = {
    "module config/experiment.py": 417,
    "class config/experiment.py:Config": 223,
    # The DQN family's whole learning side is one module by design (docs/concepts/one-step.md: one
    # step reads in the population, the replay and the algorithm's module).
    "module algorithms/dqn.py": 666,
    "class algorithms/dqn.py:Agent": 205,
}


def sizes(root: Path) -> dict:
    """'kind path[:name]' -> lines, for every module, class and function under `root`."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        source = path.read_text()
        out[f"module {rel}"] = len(source.splitlines())
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                kind = "class" if isinstance(node, ast.ClassDef) else "function"
                out[f"{kind} {rel}:{node.name}"] = max(
                    out.get(f"{kind} {rel}:{node.name}", 0), node.end_lineno - node.lineno + 1
                )
    return out


def breaches(measured: dict, allowed: dict) -> list:
    found = []
    for item, lines in measured.items():
        limit = LIMITS[item.split()[0]]
        if lines > limit and item not in allowed:
            found.append(f"{item}: {lines} lines, over the limit of {limit}")
        elif item in allowed and lines > allowed[item]:
            found.append(f"{item}: {lines} lines, grown past its listed {allowed[item]}")
    for item, listed in allowed.items():
        lines = measured.get(item)
        if lines is None or lines <= LIMITS[item.split()[0]]:
            found.append(f"{item}: now within its limit (or gone): remove it from OVER")
    return found


def test_the_package_keeps_the_house_limits():
    assert breaches(sizes(PACKAGE), OVER) == []


@pytest.mark.parametrize(
    "source, allowed, expected",
    [
        ("def f():\n" + "    x = 1\n" * 61, {}, "function m.py:f: 62 lines, over the limit of 60"),
        ("class C:\n" + "    x = 1\n" * 200, {}, "class m.py:C: 201 lines, over the limit of 200"),
        ("x = 1\n" * 401, {}, "module m.py: 401 lines, over the limit of 400"),
        ("def f():\n" + "    x = 1\n" * 70, {"function m.py:f": 65}, "grown past its listed 65"),
        ("def f():\n    pass\n", {"function m.py:f": 65}, "now within its limit"),
    ],
)
def test_a_breach_is_named(tmp_path, source, allowed, expected):
    (tmp_path / "m.py").write_text(source)
    found = breaches(sizes(tmp_path), allowed)
    assert len(found) == 1 and expected in found[0], found
