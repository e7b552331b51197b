"""docs/concepts/one-step.md names real functions: every `jaxlander.…` name in backticks resolves
(the longest importable module, then attributes), so a rename that the page missed fails here."""

import importlib
import re
import warnings
from pathlib import Path

import pytest

PAGE = Path(__file__).resolve().parent.parent / "docs" / "concepts" / "one-step.md"
NAME = re.compile(r"`(jaxlander(?:\.\w+)+)`")


def resolve(dotted: str):
    """The object `dotted` names (module path, then attributes), or raise LookupError saying which part is missing."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for i, attr in enumerate(parts[cut:], cut):
            if not hasattr(obj, attr):
                raise LookupError(f"{'.'.join(parts[:i])} has no {attr}")
            obj = getattr(obj, attr)
        return obj
    raise LookupError(f"no module of {dotted}")


def names() -> list:
    return sorted(set(NAME.findall(PAGE.read_text())))


def test_the_page_names_the_functions_of_a_step():
    found = names()
    assert len(found) >= 20, found  # the walk names each function it passes
    assert "jaxlander.population.vmapped.Population.step" in found and "jaxlander.replay.buffer.add" in found


@pytest.mark.parametrize("dotted", names())
def test_every_named_function_exists(dotted):
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # a deprecated place (learn.agent) is no place to name
        resolve(dotted)


def test_a_missing_name_is_caught():
    with pytest.raises(LookupError, match="jaxlander.algorithms.dqn.Agent has no no_such_step"):
        resolve("jaxlander.algorithms.dqn.Agent.no_such_step")
    with pytest.raises(LookupError, match="jaxlander.population has no not_a_module"):
        resolve("jaxlander.population.not_a_module.step")
