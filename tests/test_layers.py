"""The package's layers (tests/layers.py): the real tree keeps them, and the check fails for each
way of breaking them, shown on small trees written here."""

import dataclasses
import shutil
from pathlib import Path

import pytest
from layers import AGENT_FIELDS, LAYERS, violations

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


# A deprecated alias (layers.FORWARDS): it reads its old names from their new place, one layer up.
FORWARDER = (
    '"""Deprecated: moved to jaxlander.algorithms.dqn."""\n\nimport importlib\nimport warnings\n\n'
    '_MOVED = ("Agent",)\n\n\ndef __getattr__(name):\n    warnings.warn(name, DeprecationWarning)\n'
    '    return getattr(importlib.import_module("jaxlander.algorithms.dqn"), name)\n'
)
GOOD = {
    "errors.py": "",
    "config/__init__.py": "from jaxlander import errors\n",
    "learn/__init__.py": "",
    "learn/nstep.py": "from jaxlander.config import Config\nfrom jaxlander.learn import per\n",
    "learn/per.py": "import jaxlander.errors\n",
    "learn/exploration.py": "",
    "learn/agent.py": FORWARDER,
    "learn/losses.py": FORWARDER,
    "algorithms/__init__.py": "",
    "algorithms/registry.py": "from jaxlander.algorithms import dqn\n",
    "algorithms/dqn.py": "from jaxlander.learn import nstep\n\ndef f(state):\n    return state.buffer\n",
    "runtime/__init__.py": "",
    "runtime/loop.py": (
        "from jaxlander.algorithms import registry\nfrom jaxlander.learn import exploration\n\n"
        "def f(algorithm, state, m, config):\n    return algorithm.params(state), m.grad_steps, config.params\n"
    ),
    "cli/__init__.py": "def main():\n    from jaxlander.algorithms import registry  # JAX-free boundary\n",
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
            {"learn/nstep.py": "def f():\n    from jaxlander.learn import per\n"},
            "jaxlander.learn.nstep:2 imports jaxlander.learn.per inside a function",
        ),
        (
            {"learn/nstep.py": 'import importlib\n\ndef f():\n    importlib.import_module("jaxlander.learn.per")\n'},
            "jaxlander.learn.nstep:4 imports jaxlander.learn.per inside a function",
        ),
        (
            {"learn/nstep.py": FORWARDER},
            "jaxlander.learn.nstep:11 imports jaxlander.algorithms.dqn: algorithms is above learn",
        ),
        (
            {"learn/agent.py": FORWARDER.replace("jaxlander.algorithms.dqn", "jaxlander.runtime.loop")},
            "jaxlander.learn.agent:11 imports jaxlander.runtime.loop: runtime is above learn",
        ),
        (
            {"learn/agent.py": 'import importlib\n\nimportlib.import_module("jaxlander.algorithms.dqn")\n'},
            "jaxlander.learn.agent:3 imports jaxlander.algorithms.dqn: algorithms is above learn",
        ),
        (
            {"learn/agent.py": FORWARDER + "\n\ndef make_agent():\n    return 1\n"},
            "jaxlander.learn.agent:14 holds def make_agent(): (a forwarding module only forwards)",
        ),
        (
            {"learn/losses.py": "from jaxlander.config import Config\n" + FORWARDER},
            "jaxlander.learn.losses:1 holds from jaxlander.config import Config (a forwarding",
        ),
        (
            {"cli/__init__.py": "def main():\n    from jaxlander.learn import agent\n"},
            "jaxlander.cli:2 imports jaxlander.learn.agent inside a function without a one-line reason",
        ),
        (
            {"learn/per.py": "from jaxlander.learn import nstep\n"},
            "import circle: jaxlander.learn.nstep -> jaxlander.learn.per",
        ),
        ({"utils.py": ""}, "jaxlander.utils: in no layer"),
        (
            {"runtime/loop.py": "from jaxlander.algorithms import dqn\n"},
            "jaxlander.runtime.loop:1 imports jaxlander.algorithms.dqn: outside the algorithms only",
        ),
        (
            {"runtime/loop.py": "from jaxlander.learn import agent\n"},
            "jaxlander.runtime.loop:1 imports jaxlander.learn.agent: above the algorithms, learn/ is reached",
        ),
        (
            {"runtime/loop.py": "def f(state):\n    return state.buffer\n"},
            "jaxlander.runtime.loop:2 reads state.buffer",
        ),
        ({"runtime/loop.py": "def f(s):\n    return s.hp.td_target\n"}, "jaxlander.runtime.loop:2 reads s.hp"),
        (
            {"runtime/loop.py": "def f(loaded):\n    return loaded.state.params[0]\n"},
            "jaxlander.runtime.loop:2 reads loaded.state.params",
        ),
        ({"runtime/loop.py": "def f(state):\n    return state.grad_steps\n"}, "reads state.grad_steps"),
    ],
)
def test_each_way_of_breaking_the_layers_is_named(tmp_path, files, fragment):
    found = violations(write(tmp_path, {**GOOD, **files}))
    assert any(fragment in v for v in found), found


def test_a_relative_import_is_refused(tmp_path):
    with pytest.raises(ValueError, match="relative import"):
        violations(write(tmp_path, {**GOOD, "learn/nstep.py": "from . import per\n"}))


def test_a_read_of_an_agent_field_planted_in_the_real_tree_is_named(tmp_path):
    """The attribute check on the package itself, with one read of the DQN agent's insides added
    to the training loop: the real tree passes (above), the planted read does not."""
    pkg = tmp_path / "jaxlander"
    shutil.copytree(PACKAGE, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    loop = pkg / "runtime" / "loop.py"
    loop.write_text(loop.read_text() + "\n\ndef _planted(result):\n    return result.state.target_params\n")
    line = len(loop.read_text().splitlines())
    assert violations(pkg) == [
        f"jaxlander.runtime.loop:{line} reads result.state.target_params: an algorithm's field, read through the "
        "protocol instead"
    ]


# Names of the DQN agent's classes that other objects share, so a read of one says nothing: a
# tuple's count and index, numpy's flatten, JAX's key, the records' episodes and env_steps, an
# Optuna distribution's choices, a replay's sample, Population's own greedy_action.
SHARED_NAMES = {"count", "index", "flatten", "key", "episodes", "env_steps", "choices", "sample", "greedy_action"}


def test_the_attribute_check_names_every_field_of_the_dqn_agent():
    """AGENT_FIELDS covers the DQN family's state, hyperparameters and agent, less the names a
    Config, the protocol or Population also has (those are read through them), so a field added
    to the agent is checked without anyone remembering to list it."""
    from jaxlander.algorithms import dqn as agent
    from jaxlander.algorithms import protocol
    from jaxlander.config import Config
    from jaxlander.population.vmapped import Population

    fields = set(agent.AgentState.__dataclass_fields__) | set(agent.HParams.__dataclass_fields__)
    fields |= {n for n in agent.Agent._fields} | {n for n in dir(agent.Agent) if not n.startswith("_")}
    others = {f.name for f in dataclasses.fields(Config)} | {n for n in dir(Population) if not n.startswith("_")}
    others |= set(protocol.Algorithm._fields) | set(protocol.Checkpointing._fields) | set(protocol.Metrics._fields)
    assert fields - others - SHARED_NAMES <= set(AGENT_FIELDS)
    assert {"params", "grad_steps"} <= set(AGENT_FIELDS)  # a state's own, though the protocol names them too
