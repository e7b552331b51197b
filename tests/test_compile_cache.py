"""The persistent compilation cache (jaxlander/system/compile_cache.py): the same results without it, with
an empty one and with one an earlier run filled; a corrupted, unwritable or full cache costs at
most one warning line, never the run; `--no-compile-cache` writes nothing.

The CLI runs through tests/cache_runner.py (`jaxlander.cli.main` as `python -m jaxlander.cli` runs
it), which records jax's monitoring events: a hit is `/jax/compilation_cache/cache_hits`, an
entry written `/jax/compilation_cache/cache_misses`. jax's cache key holds the cache directory's
path (the GPU autotune cache's place is a compile option), so a filled cache is only ever hit in
place: these tests never copy one to use it elsewhere. The tests that start CLI processes
(12-30 s each) are marked slow; the in-process ones are not.
"""

import json
import os
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import jax
import pytest
from study_support import cli_env, rows, summary
from support import pinned_config

from jaxlander.api.training import train
from jaxlander.system import compile_cache

TESTS = Path(__file__).parent
RUN = [
    "--env-id",
    "CartPole-v1",
    "--preset",
    "report",
    "--buffer-size",
    "5000",
    "--learning-starts",
    "100",
    "--batch-size",
    "32",
    "--hidden",
    "16",
    "16",
    "--total-steps",
    "600",
    "--log-every",
    "200",
    "--checkpoint-every",
    "300",
    "--keep-checkpoints",
    "5",
    "--eval-episodes",
    "2",
    "--no-stop-when-solved",
    "--no-progress",
    "--no-pin-cpu",
]
USED, HITS, WRITES = (
    "/jax/compilation_cache/compile_requests_use_cache",
    "/jax/compilation_cache/cache_hits",
    "/jax/compilation_cache/cache_misses",
)
COMPILES = "/jax/core/compile/backend_compile_duration"  # every compilation, cached or not


def run_cli(tmp: Path, *args, cache: Path | None = None, xdg: Path | None = None, **env):
    """`jaxlander ARGS` with JAX_COMPILATION_CACHE_DIR=cache, or (xdg) the default place under
    XDG_CACHE_HOME=xdg; the process and its monitoring event counts."""
    events = tmp / f"events-{len(list(tmp.glob('events-*')))}.json"
    environ = cli_env(CACHE_EVENTS=str(events), **env)
    environ.pop("JAX_COMPILATION_CACHE_DIR", None)
    environ.pop("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", None)  # jaxlander's own setting, as for a user
    if cache is not None:
        environ["JAX_COMPILATION_CACHE_DIR"] = str(cache)
    if xdg is not None:
        environ["XDG_CACHE_HOME"] = str(xdg)
    p = subprocess.run(
        [sys.executable, str(TESTS / "cache_runner.py"), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
        env=environ,
    )
    counts = Counter(json.loads(events.read_text())["counts"]) if events.exists() else Counter()
    return p, counts


def entries(cache: Path) -> dict:
    """The cache's entries, name -> bytes."""
    return {p.name: p.read_bytes() for p in cache.glob("*-cache")} if cache.is_dir() else {}


def assert_same_results(run: Path, reference: Path) -> None:
    for name in ("episodes.csv", "metrics.csv"):
        assert rows(run / name) == rows(reference / name), name
    assert summary(run / "summary.json") == summary(reference / "summary.json")


def assert_one_cache_warning(p) -> None:
    assert p.returncode == 0, p.stderr
    lines = p.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxlander: warning: the compilation cache "), p.stderr


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The run without the cache (--no-compile-cache with JAX_COMPILATION_CACHE_DIR set, which
    jax alone would obey): (run dir, events, that cache dir)."""
    tmp = tmp_path_factory.mktemp("off")
    p, counts = run_cli(tmp, "train", *RUN, "--out", tmp / "run", "--no-compile-cache", cache=tmp / "cache")
    assert p.returncode == 0, p.stderr
    return tmp / "run", counts, tmp / "cache"


@pytest.fixture(scope="module")
def filled(tmp_path_factory):
    """A first run with the cache in its default place, empty before: (tmp, run dir, events, cache dir)."""
    tmp = tmp_path_factory.mktemp("filled")
    p, counts = run_cli(tmp, "train", *RUN, "--out", tmp / "run", xdg=tmp / "xdg")
    assert p.returncode == 0, p.stderr
    assert "cache" not in p.stderr, p.stderr
    return tmp, tmp / "run", counts, tmp / "xdg" / "jaxlander" / "xla" / compile_cache.cpu_identity()


@pytest.mark.slow
def test_no_compile_cache_writes_nothing(reference):
    run, counts, cache = reference
    assert counts[COMPILES] > 10  # it compiled its programs, none through the cache
    assert counts[USED] == 0 and not cache.exists()


@pytest.mark.slow
def test_an_empty_cache_is_filled_with_the_same_results(reference, filled):
    tmp, run, counts, cache = filled
    written = entries(cache)
    assert [p.name for p in (tmp / "xdg" / "jaxlander" / "xla").iterdir()] == [cache.name]
    assert counts[HITS] == 0 and counts[WRITES] == counts[USED] == len(written) > 10
    assert_same_results(run, reference[0])


@pytest.mark.slow
def test_a_filled_cache_is_hit_with_the_same_results(reference, filled):
    tmp, _, first, cache = filled
    before = entries(cache)
    p, counts = run_cli(tmp, "train", *RUN, "--out", tmp / "second", xdg=tmp / "xdg")
    assert p.returncode == 0 and "cache" not in p.stderr, p.stderr
    assert counts[HITS] == counts[USED] == first[USED] and counts[WRITES] == 0  # every program read back
    assert entries(cache) == before
    assert_same_results(tmp / "second", reference[0])


@pytest.mark.slow
def test_evaluate_uses_the_cache_unless_told_not_to(reference, filled):
    tmp, run, _, cache = filled
    on, on_counts = run_cli(tmp, "evaluate", run, "--episodes", 2, xdg=tmp / "xdg")
    off, off_counts = run_cli(tmp, "evaluate", run, "--episodes", 2, "--no-compile-cache", xdg=tmp / "xdg")
    assert on.returncode == off.returncode == 0, on.stderr + off.stderr
    assert on_counts[USED] > 0 and off_counts[USED] == 0 < off_counts[COMPILES]
    assert json.loads(on.stdout) == json.loads(off.stdout)


@pytest.mark.slow
def test_a_corrupted_cache_warns_once_and_is_repaired(reference, filled):
    tmp, _, first, cache = filled
    backup = tmp / "backup"
    shutil.copytree(cache, backup)
    try:
        for i, path in enumerate(sorted(cache.glob("*-cache"))):  # cut short (a killed write) or garbage
            path.write_bytes(path.read_bytes()[:100] if i % 2 else os.urandom(3000))
            os.utime(path, (path.stat().st_atime, path.stat().st_mtime - 3600))  # broken an hour ago
        p, counts = run_cli(tmp, "train", *RUN, "--out", tmp / "corrupted", xdg=tmp / "xdg")
        assert_one_cache_warning(p)
        assert counts[HITS] == 0
        assert_same_results(tmp / "corrupted", reference[0])
        again, counts = run_cli(tmp, "train", *RUN, "--out", tmp / "repaired", xdg=tmp / "xdg")
        assert again.returncode == 0 and "cache" not in again.stderr, again.stderr
        assert counts[HITS] == counts[USED] == first[USED]  # the broken entries were written afresh
        assert_same_results(tmp / "repaired", reference[0])
    finally:
        shutil.rmtree(cache)
        shutil.copytree(backup, cache)


@pytest.mark.slow
def test_an_unwritable_cache_warns_once_and_runs_without(reference, tmp_path):
    (tmp_path / "file").write_text("a regular file: nothing can be made under it, even by root\n")
    p, counts = run_cli(tmp_path, "train", *RUN, "--out", tmp_path / "run", cache=tmp_path / "file" / "cache")
    assert_one_cache_warning(p)
    assert "cannot be written" in p.stderr and counts[USED] == 0
    assert_same_results(tmp_path / "run", reference[0])


@pytest.mark.slow
def test_a_full_disk_warns_once_and_leaves_no_broken_entry(reference, tmp_path):
    cache = tmp_path / "cache"
    p, counts = run_cli(tmp_path, "train", *RUN, "--out", tmp_path / "run", cache=cache, CACHE_FULL_DISK="1")
    assert_one_cache_warning(p)
    assert "No space left on device" in p.stderr and counts[WRITES] > 10
    assert entries(cache) == {}  # every half-written entry removed (jax would never rewrite one)
    assert_same_results(tmp_path / "run", reference[0])


@pytest.mark.slow
@pytest.mark.parametrize("flag", [[], ["--no-compile-cache"]], ids=["cache", "no-compile-cache"])
def test_resume_takes_the_choice(reference, tmp_path, flag):
    run = tmp_path / "run"
    shutil.copytree(reference[0], run)
    (run / "summary.json").unlink()
    shutil.rmtree(run / "checkpoints" / "ckpt-000000000600")  # as if it had stopped after step 300
    p, counts = run_cli(tmp_path, "train", "--resume", run, "--no-pin-cpu", *flag, cache=tmp_path / "cache")
    assert p.returncode == 0 and "cache" not in p.stderr, p.stderr
    assert counts[COMPILES] > 10
    assert (
        (counts[USED] > 0 and len(entries(tmp_path / "cache")) > 0)
        if not flag
        else (counts[USED] == 0 and not (tmp_path / "cache").exists())
    )
    assert_same_results(run, reference[0])


# ---- in-process ---------------------------------------------------------------------------------

_events = Counter()


@pytest.fixture(scope="module")
def listener():
    """One listener for the module's tests (jax cannot unregister one)."""
    jax.monitoring.register_event_listener(lambda event, **kw: _events.update([event]))
    jax.monitoring.register_event_duration_secs_listener(lambda event, duration, **kw: _events.update([event]))


@pytest.fixture
def events(listener):
    """jax's monitoring events from here on; the session's cache again afterwards."""
    _events.clear()
    yield _events
    compile_cache.apply(True)


@pytest.mark.slow  # two trainings
def test_train_compile_cache_false_after_a_cached_train_compiles_without_it(tmp_path, events):
    small = dict(total_steps=300, learning_starts=100, batch_size=32, buffer_size=1000, log_every=100)
    train(pinned_config(**small, hidden=(12, 12)), compile_cache=tmp_path / "cache")
    written = entries(tmp_path / "cache")
    assert events[USED] > 0 and events[WRITES] == len(written) > 0
    events.clear()
    train(pinned_config(**small, hidden=(10, 10)), compile_cache=False)  # new shapes: new programs
    assert events[COMPILES] > 0 and events[USED] == 0
    assert entries(tmp_path / "cache") == written


def test_default_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "relative/as-is")
    assert compile_cache.default_dir() == Path("relative/as-is")
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    here = compile_cache.default_dir()
    assert here.parent == tmp_path / "xdg" / "jaxlander" / "xla" and len(here.name) == 12
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert compile_cache.default_dir() == tmp_path / "home" / ".cache" / "jaxlander" / "xla" / here.name
    monkeypatch.setattr("platform.machine", lambda: "another-cpu")  # another CPU, another directory
    assert compile_cache.default_dir().name != here.name


def test_jax_entry_warnings_are_one_line_and_never_errors(tmp_path):
    """jax's per-program warnings, as jax's compiler module (jax/_src/compiler) words them, under `-W error`: no
    exception, one line; a failed read removes that program's entries and no other's, but not an
    entry written in the last minute (another process may be writing it: jax writes in place)."""
    names = {
        "old": f"jit_stage-{'a' * 64}-cache",
        "other": f"jit_step-{'b' * 64}-cache",
        "young": f"jit_act-{'c' * 64}-cache",
    }
    for age, name in names.items():
        (tmp_path / name).write_bytes(b"cut short")
        if age != "young":
            os.utime(tmp_path / name, (0, (tmp_path / name).stat().st_mtime - 3600))
    script = f"""
import warnings
from jaxlander.system import compile_cache
compile_cache.apply({str(tmp_path)!r})
warnings.warn("Error reading persistent compilation cache entry for 'jit_act': error: Error -5 while decompressing")
warnings.warn("Error reading persistent compilation cache entry for 'jit_stage': error: Error -5 while decompressing")
warnings.warn("Error writing persistent compilation cache entry for 'jit_init': OSError: [Errno 28] No space left")
"""
    p = subprocess.run(
        [sys.executable, "-W", "error", "-c", script], capture_output=True, text=True, timeout=60, env=cli_env()
    )
    assert_one_cache_warning(p)
    assert "could not read an entry of jit_stage" in p.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == sorted([names["other"], names["young"]])
