"""The import graph of a package, read from its source (AST, nothing imported), and the rules of
jaxlander's layers: `python tests/layers.py` prints the graph's violations, `tests/test_layers.py`
asserts there are none."""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

# From the top down: a module may import its own subpackage and the layers below it, never above.
# (`__main__` is `python -m jaxlander`: the CLI's entry point, above it.)
LAYERS = (
    "__main__",
    "cli",
    "study",
    "api",
    "runtime",
    "population",
    "algorithms",
    "learn",
    "replay",
    "system",
    "envs",
    "config",
    "errors",
)
# The algorithms behind one protocol (algorithms/protocol.py): outside the algorithms' package only
# its protocol and its registry are imported, and the layers above it reach learn/ (the DQN family's
# agent, losses, networks, n-step and PER parts) only for its two family-free helpers, ε-greedy
# actions (evaluation with --eval-epsilon) and the backend's matmul precision.
ALGORITHMS_PUBLIC = ("algorithms.protocol", "algorithms.registry")
LEARN_SHARED = ("learn.exploration", "learn.precision")
# The one place a module may import one of ours inside a function: the CLI, which must claim its
# core and parse its flags before JAX is imported (system/placement.py says why).
LOCAL_IMPORTS_ALLOWED = ("cli",)
# Deprecated aliases: a module whose contents moved keeps its old names for one release through
# a module `__getattr__` that warns and reads the name from the new module, imported there (on
# first use, `importlib.import_module` of a literal name). That one import, from the new place's
# layer (above or beside), is the exception: only in the module listed, only of its new place,
# only inside its `__getattr__`, and the module holds nothing else but its name tables (`forwarders`).
FORWARDS = {"learn.agent": "algorithms.dqn", "learn.losses": "algorithms.dqn"}


@dataclass(frozen=True)
class Import:
    source: str  # the importing module, e.g. "runtime.loop"
    target: str  # the imported module or package, e.g. "learn.agent" or "config"
    line: int
    local: bool  # inside a function
    reason: str  # the comment on the import's line (local imports must give one)
    function: str = ""  # the module-level function it is in ("" at the top level or in a class)


def modules(root: Path) -> dict[str, Path]:
    """Module name (relative to the package, "" for its __init__) -> file."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def imports(root: Path, package: str = "jaxlander") -> list[Import]:
    """Every import of `package`'s own modules found in its files."""
    mods = modules(root)
    found = []
    for name, path in mods.items():
        text = path.read_text()
        lines = text.splitlines()
        tree = ast.parse(text)

        def visit(node, local, function):
            for child in ast.iter_child_nodes(node):
                inner = local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
                if node is tree and isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    function = child.name
                elif node is tree:
                    function = ""
                targets = []
                if is_import_module_call(child):  # importlib.import_module of a literal name: an import too
                    targets = [child.args[0].value]
                elif isinstance(child, ast.Import):
                    targets = [a.name for a in child.names]
                elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                    targets = [
                        f"{child.module}.{a.name}"
                        if f"{child.module}.{a.name}"[len(package) + 1 :] in mods
                        else child.module
                        for a in child.names
                    ]
                elif isinstance(child, ast.ImportFrom) and child.level:
                    raise ValueError(f"{path}:{child.lineno}: relative import; write it absolute")
                for t in dict.fromkeys(targets):
                    if t == package or t.startswith(package + "."):
                        line = lines[child.lineno - 1]
                        reason = line.split("#", 1)[1].strip() if "#" in line else ""
                        found.append(Import(name, t[len(package) + 1 :], child.lineno, inner, reason, function))
                visit(child, inner, function)

        visit(tree, False, "")
    return found


def is_import_module_call(node) -> bool:
    """`importlib.import_module("<literal>")` (or a bare `import_module("<literal>")`)."""
    if not isinstance(node, ast.Call) or len(node.args) != 1 or not isinstance(node.args[0], ast.Constant):
        return False
    func = ast.unparse(node.func)
    return func in ("importlib.import_module", "import_module") and isinstance(node.args[0].value, str)


def is_forward(imp: Import) -> bool:
    """The one import a deprecated alias module makes (FORWARDS): its new place, in `__getattr__`."""
    return FORWARDS.get(imp.source) == imp.target and imp.local and imp.function == "__getattr__"


def forwarders(root: Path, package: str = "jaxlander") -> list[str]:
    """What a module of FORWARDS holds beyond forwarding: anything at its top level but its
    docstring, imports of the standard library, assignments of literal name tables, `__getattr__`
    and `__dir__`; and any other import of ours in it."""
    out = []
    mods = modules(root)
    for module in FORWARDS:
        if module not in mods:
            out.append(f"{package}.{module}: a forwarding module (FORWARDS) that is not there")
            continue
        for node in ast.parse(mods[module].read_text()).body:
            where = f"{package}.{module}:{node.lineno}"
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
                continue
            if isinstance(node, ast.Import) and all(not a.name.startswith(package) for a in node.names):
                continue
            if isinstance(node, ast.Assign) and _literal(node.value):
                continue
            if isinstance(node, ast.FunctionDef) and node.name in ("__getattr__", "__dir__"):
                continue
            out.append(f"{where} holds {ast.unparse(node).splitlines()[0]} (a forwarding module only forwards)")
    return out


def _literal(node) -> bool:
    try:
        ast.literal_eval(node)
    except ValueError:
        return False
    return True


def layer(module: str) -> str:
    return module.split(".")[0]


def violations(root: Path, package: str = "jaxlander") -> list[str]:
    """What breaks the layers in `root` (the package's directory), one line each."""
    out = []
    found = imports(root, package)
    for m in modules(root):
        if m and layer(m) not in LAYERS:
            out.append(f"{package}.{m}: in no layer (LAYERS lists {', '.join(LAYERS)})")
    for imp in found:
        src, dst = layer(imp.source), layer(imp.target)
        where = f"{package}.{imp.source}:{imp.line}"
        if imp.source == "" or src not in LAYERS or dst not in LAYERS:
            continue
        if is_forward(imp):
            continue
        if LAYERS.index(dst) < LAYERS.index(src):
            out.append(f"{where} imports {package}.{imp.target}: {dst} is above {src}")
        if dst == "algorithms" and src != "algorithms" and imp.target not in ALGORITHMS_PUBLIC:
            out.append(
                f"{where} imports {package}.{imp.target}: outside the algorithms only "
                f"{' and '.join(package + '.' + m for m in ALGORITHMS_PUBLIC)} are imported"
            )
        above = LAYERS.index(src) < LAYERS.index("algorithms")
        if dst == "learn" and above and imp.target not in LEARN_SHARED:
            out.append(
                f"{where} imports {package}.{imp.target}: above the algorithms, learn/ is reached through "
                f"the algorithm protocol (only {', '.join(package + '.' + m for m in LEARN_SHARED)} are shared)"
            )
        if imp.local and src not in LOCAL_IMPORTS_ALLOWED:
            out.append(f"{where} imports {package}.{imp.target} inside a function")
        elif imp.local and not imp.reason:
            out.append(f"{where} imports {package}.{imp.target} inside a function without a one-line reason")
    out += forwarders(root, package)
    out += [
        f"import circle: {' -> '.join(package + '.' + m for m in c)}"
        for c in cycles([i for i in found if not is_forward(i)])
    ]
    out += [
        f"{package}.{r.module}:{r.line} reads {r.text}: an algorithm's field, read through the protocol instead"
        for r in field_reads(root)
    ]
    return out


# What the DQN family's agent holds (algorithms.dqn: AgentState, HParams, Agent), which no module
# outside the algorithms reads: the import graph cannot see `state.buffer`, so `field_reads` looks
# at attribute reads. A name the protocol also has (`Algorithm.params`, `Metrics.grad_steps`) is read
# through it: as a call (`algorithm.params(state)`) or on a protocol record (RECEIVERS).
# tests/test_layers.py checks that this list covers every field of the family's classes that no
# Config field, protocol member or generic name shares.
AGENT_FIELDS = (
    "params",
    "target_params",
    "opt_state",
    "buffer",
    "grad_steps",
    "nstep",
    "hp",
    "td_target",
    "use_target",
    "eps_per_episode",
    "per",
    "sigma0",
    "replay",
    "network",
    "optimizer",
    "unravel",
    "gradient_steps",
    "train_step",
    "act_if_active",
    "observe",
)
# Receivers (as written) of a read of one of those names that are not an agent: the name is theirs.
RECEIVERS = {
    "params": (
        "self",  # trained.Policy's, trials.Trials' own
        "self.config",  # Config.params: "best" or "final"
        "config",
        "c",  # a Config (config/rules.py)
        "ns",  # argparse
        "policy",  # trained.Policy.params: one agent's greedy params
        "p",  # a Policy (episodes.evaluate_policies)
        "first",  # an Optuna trial
        "trial",
        "t",
        "b",
        "study.best_trial",
        "trials[number]",
    ),
    "grad_steps": ("m",),  # protocol.Metrics
    "replay": ("est",),  # system.memory.Estimate
}
# Where an algorithm's fields are read freely: the algorithms and their parts.
FIELDS_READ_IN = ("algorithms", "learn", "replay")


@dataclass(frozen=True)
class Read:
    module: str
    line: int
    text: str  # the read as written, e.g. "state.buffer"


def field_reads(root: Path, names=AGENT_FIELDS, receivers=RECEIVERS, exempt=FIELDS_READ_IN) -> list[Read]:
    """Every read `x.name` of an agent field `name` in a module outside `exempt`'s layers, except
    a call of it (`x.params(state)`: the protocol's function) and a read on one of `receivers[name]`."""
    found = []
    for module, path in modules(root).items():
        if module and layer(module) in exempt:
            continue
        tree = ast.parse(path.read_text())
        called = {id(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
        for node in ast.walk(tree):
            if not isinstance(node, ast.Attribute) or node.attr not in names or id(node) in called:
                continue
            owner = ast.unparse(node.value)
            if owner not in receivers.get(node.attr, ()):
                found.append(Read(module, node.lineno, f"{owner}.{node.attr}"))
    return found


def cycles(found: list[Import]) -> list[list[str]]:
    """The import circles among modules (a package's __init__ counts as a module), each once."""
    graph: dict[str, set] = {}
    for imp in found:
        graph.setdefault(imp.source, set()).add(imp.target)
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def strong(v):  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in list(graph):
        if v not in index:
            strong(v)
    return out


if __name__ == "__main__":
    root = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent / "jaxlander")
    problems = violations(root)
    print("\n".join(problems) or "the layers hold")
    sys.exit(1 if problems else 0)
