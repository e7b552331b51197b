"""Docs that cannot rot: every reference in the README, the docs site and jaxlander's docstrings and
comments names something that exists (a `jaxlander/...py` path, a dotted `jaxlander.x.y` name, a
repository file named with its extension), module docstrings stay short, and jaxlander's comments
carry no one machine's words and no issue numbers. All of it read from source (AST and tokens),
nothing imported, so the quick tier pays milliseconds."""

import ast
import io
import re
import subprocess
import tokenize
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
PACKAGE = ROOT / "jaxlander"
MODULES = sorted(PACKAGE.rglob("*.py"))
# The tests' docstrings and comments name modules too; this file names made-up ones on purpose.
TESTS = sorted(p for p in (ROOT / "tests").glob("*.py") if p.name != "test_docs.py")
PAGES = [ROOT / "README.md", *sorted(p for p in (ROOT / "docs").rglob("*.md") if "_build" not in p.parts)]
# Files a run, a tune or a user writes, and names the docs use as examples: not repository files.
RUN_OUTPUTS = {
    "config.json",
    "episodes.csv",
    "metrics.csv",
    "evals.csv",
    "summary.json",
    "execution.json",
    "placement.json",
    "tracking.json",
    "heartbeat.json",
    "study.json",
    "tune.json",
    "trials.csv",
    "best.toml",
    "optuna.db",
    "meta.json",
    "state.npz",
    "host.npz",
    "host.json",
    "params.npz",
    "policy.json",
    "numerics.json",
    "fig.csv",
    "fig.png",
    "FIG.csv",
    "FIG.png",
    "study.png",
    "exp.toml",
    "space.toml",
    "SPACE.toml",
    "FILE.yaml",
    "mycustom.py",
    "munchausen_dqn.py",  # the module docs/concepts/new-algorithm.md writes
    "bench.json",  # `jaxlander bench --json` in docs/guide/bench.md
    "study.sbatch",
    "ep.mp4",
    "agent0-ep50.mp4",
    "agent0-ep100.mp4",
    "optimization_history.png",
    "param_importances.png",
    "sitecustomize.py",
    "cache_key.py",
    "dispatch.py",
    "hyperparams_opt.py",
    "c51_jax.py",
    "dqn_jax.py",
    "README.md",
}
FILE = re.compile(r"(?<![\w./<>-])((?:\.\./)*[\w.-]+(?:/[\w.-]+)*\.(?:py|md|toml|json|csv|txt|yaml|yml|png|sh))\b")
PATH = re.compile(r"(?<![\w/.-])(jaxlander/[\w/]+\.py)\b")
DOTTED = re.compile(r"(?<![\w.])(jaxlander(?:\.[A-Za-z_]\w*)+)")


@lru_cache(maxsize=1)
def repository_files() -> frozenset:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
        files = set(out.split())
    except (OSError, subprocess.CalledProcessError):
        files = {str(p.relative_to(ROOT)) for p in ROOT.rglob("*") if p.is_file()}
    files |= {str(p.relative_to(ROOT)) for p in (ROOT / "docs").rglob("*.md")}  # pages not yet committed
    return frozenset(files)


@lru_cache(maxsize=None)
def comments_and_docstrings(path: Path) -> str:
    """The comments and docstrings (module, class, function and attribute) of a module."""
    source = path.read_text()
    texts = [t.string for t in tokenize.generate_tokens(io.StringIO(source).readline) if t.type == tokenize.COMMENT]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            texts.append(node.value.value)
    return "\n".join(texts)


def sources():
    """(where, text, directory) of every text whose references must resolve."""
    for page in PAGES:
        yield str(page.relative_to(ROOT)), page.read_text(), page.parent
    for module in MODULES:
        yield str(module.relative_to(ROOT)), comments_and_docstrings(module), module.parent
    for test in TESTS:
        yield str(test.relative_to(ROOT)), comments_and_docstrings(test), test.parent


@lru_cache(maxsize=None)
def top_level_names(path: Path) -> frozenset:
    """What a module defines or imports at its top level, its lazy exports (`_LAZY`) included, and
    the members of its classes as `Class.member`."""
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
            if isinstance(node, ast.ClassDef):
                for item in node.body:
                    if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                        names.add(f"{node.name}.{item.name}")
                    elif isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
                        names.add(f"{node.name}.{item.target.id}")
                    elif isinstance(item, ast.Assign):
                        names |= {f"{node.name}.{t.id}" for t in item.targets if isinstance(t, ast.Name)}
        elif isinstance(node, ast.Assign):
            names |= {t.id for t in node.targets if isinstance(t, ast.Name)}
            if any(isinstance(t, ast.Name) and t.id == "_LAZY" for t in node.targets):
                names |= {k.value for k in node.value.keys}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
    return frozenset(names)


def module_file(parts: list) -> Path | None:
    base = ROOT.joinpath(*parts)
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def resolves(dotted: str) -> bool:
    """Whether `jaxlander.a.b.c` names a module, or a name defined in one (a class member too)."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        path = module_file(parts[:cut])
        if path is not None:
            rest = parts[cut:]
            return not rest or ".".join(rest[:2]) in top_level_names(path) or rest[0] in top_level_names(path)
    return False


def file_exists(name: str, directory: Path) -> bool:
    if name.split("/")[-1] in RUN_OUTPUTS:
        return True
    files = repository_files()
    if "/" not in name:
        return any(f.split("/")[-1] == name for f in files)
    for base in (ROOT, PACKAGE, directory):
        try:
            rel = str((base / name).resolve().relative_to(ROOT.resolve()))
        except ValueError:
            continue
        if rel in files or (ROOT / rel).exists():
            return True
    return False


def test_every_reference_resolves():
    broken = []
    for where, text, directory in sources():
        for path in PATH.findall(text):
            if not (ROOT / path).is_file():
                broken.append(f"{where}: {path}")
        for dotted in DOTTED.findall(text):
            if not resolves(dotted.rstrip(".")):
                broken.append(f"{where}: {dotted}")
        for name in FILE.findall(text):
            if not name.startswith("jaxlander.") and not file_exists(name, directory):
                broken.append(f"{where}: {name}")
    assert not broken, "references to nothing:\n" + "\n".join(sorted(set(broken)))


def test_the_reference_checker_catches_what_is_missing():
    assert resolves("jaxlander.train") and resolves("jaxlander.study.train") and resolves("jaxlander.Config")
    assert resolves("jaxlander.api.video.VideoRecorder") and resolves("jaxlander.errors.StudyFailed")
    assert not resolves("jaxlander.losses.register_td_target") and not resolves("jaxlander.api.video.Nothing")
    assert file_exists("BENCHMARKS.md", ROOT) and file_exists("runtime/heartbeat.py", ROOT)
    assert not file_exists("jaxlander/shards.py", ROOT) and not file_exists("DESIGN.md", ROOT)
    assert file_exists("episodes.csv", ROOT)  # a run's output, on the allowlist


@pytest.mark.parametrize("module", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_module_docstring_says_what_it_is_for_in_at_most_15_lines(module):
    # What the module is for and how to use it; measurements and their history go to BENCHMARKS.md.
    doc = ast.get_docstring(ast.parse(module.read_text().split("\n\n\n", 1)[0] + "\n"), clean=False)
    assert doc and doc.strip(), f"{module} has no module docstring"
    assert len(doc.strip("\n").splitlines()) <= 15, f"{module}: {len(doc.splitlines())} lines"


# One machine's words ("this CPU", "this 2-core machine"), issue numbers, and the history phrases that
# are never ordinary words in a reference ("as before", "today's run"); other history is found by reading.
WORDS = re.compile(
    r"\bthis (?:[\w-]+ )?(?:CPU|machine|VM)\b|\bissues? #?\d+"
    r"|\bas before\b|\btoday'?s (?:run|tree|placement|machine)\b",
    re.I,
)
# The TOML files shipped inside the package (config/zoo/): their comments are read by users too.
PACKAGED_TOML = sorted(PACKAGE.rglob("*.toml"))


def words_found(texts) -> list:
    return [f"{where}: {hit.group(0)!r}" for where, text in texts for hit in WORDS.finditer(text)]


def test_comments_name_no_one_machine_no_issue_numbers_and_no_history():
    texts = [(m.relative_to(ROOT), comments_and_docstrings(m)) for m in MODULES]
    texts += [
        (f.relative_to(ROOT), "\n".join(line for line in f.read_text().splitlines() if "#" in line))
        for f in PACKAGED_TOML
    ]
    found = words_found(texts)
    assert not found, "\n".join(found)


def test_the_words_check_catches_them():
    planted = [("x.py", "On this 2-core machine it ran 2x (issue 29), exactly as before; today's run too.")]
    assert len(words_found(planted)) == 4
    assert not words_found([("x.py", "the machine's cores; before the newest step; this run")])


README_MAX_LINES = 200


def ci_commands() -> list:
    """The commands .ci/run runs after making its venv, as a user types them (pip's --quiet dropped)."""
    lines = (ROOT / ".ci/run").read_text().splitlines()
    run = [line.replace(" --quiet", "") for line in lines if line.startswith(("python -m", "ruff "))]
    return [line for line in run if "--upgrade pip" not in line]


def test_the_readme_tests_and_installs_as_ci_does():
    readme = (ROOT / "README.md").read_text()
    commands = ci_commands()
    assert any("pip install -e" in c for c in commands) and commands[-1] == "python -m pytest -q"
    missing = [c for c in commands if c not in readme.splitlines()]
    assert not missing, f"README.md lacks .ci/run's commands, line for line: {missing}"


def test_readme_is_short():
    lines = len((ROOT / "README.md").read_text().splitlines())
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines (at most {README_MAX_LINES}: prose goes into docs/)"


# `BENCHMARKS.md, "Section"` (or BENCHMARKS.md`, "Section"): the section must be a heading of BENCHMARKS.md.
BENCHMARKS_SECTION = re.compile(r"BENCHMARKS\.md`?,\s+\"([^\"]+)\"")


def benchmarks_headings() -> set:
    text, fence, headings = (ROOT / "BENCHMARKS.md").read_text(), False, set()
    for line in text.splitlines():
        if line.startswith("```"):
            fence = not fence
        elif not fence and line.startswith("#"):
            headings.add(line.lstrip("#").strip())
    return headings


def missing_sections(texts, headings) -> list:
    return [
        f"{where}: {name!r}"
        for where, text in texts
        for name in BENCHMARKS_SECTION.findall(text)
        if " ".join(name.split()) not in headings
    ]


def test_every_benchmarks_section_cited_exists():
    texts = [(where, text) for where, text, _ in sources()]
    texts += [(f.relative_to(ROOT), f.read_text()) for f in PACKAGED_TOML]
    missing = missing_sections(texts, benchmarks_headings())
    assert not missing, "BENCHMARKS.md has no such section:\n" + "\n".join(missing)


def test_the_section_check_catches_a_missing_one():
    headings = benchmarks_headings()
    assert {"Speed and ceilings", "Peers", "Scaling", "Learning results", "Tuning"} <= headings
    text = 'see BENCHMARKS.md, "Speed and\n    ceilings", and BENCHMARKS.md, "Throughput, first attempt"'
    assert missing_sections([("x.py", text)], headings) == ["x.py: 'Throughput, first attempt'"]


def test_every_module_is_in_the_architecture_page():
    page = (ROOT / "docs/concepts/architecture.md").read_text()
    missing = [
        str(m.relative_to(PACKAGE))
        for m in MODULES
        if m.name != "__init__.py" and f"`{m.name}`" not in page and f"`{m.stem}`" not in page
    ]
    assert not missing, missing
