"""experiments/report_kinds.py: the report's verdicts of two CPU kinds side by side, from their
results.json (a verdict that differs is named, with how its intervals moved)."""

import importlib.util
import json
from pathlib import Path

import pytest

EXPERIMENTS = Path(__file__).parent.parent / "experiments"
spec = importlib.util.spec_from_file_location("report_kinds", EXPERIMENTS / "report_kinds.py")
report_kinds = importlib.util.module_from_spec(spec)
spec.loader.exec_module(report_kinds)


def results(cpu: str, avx512: bool, verdict: str, lo: float, hi: float) -> dict:
    config = {"seeds": list(range(10)), "solved": 10, "n": 10}
    config.update(episodes_iqm=[300, 250, 350], eval_iqm=[210, 190, 230])
    return {
        "machine": {"cpu": cpu, "avx512": avx512, "cores": 2},
        "configs": {"DQN": config, "DDQN hard 200": dict(config, solved=9)},
        "verdicts": [
            {"claim": "A is about as good as B", "verdict": verdict, "cis": {"episodes IQM difference": [lo, hi]}},
            {"claim": "B solves", "verdict": "partly supports", "cis": {"episodes IQM": [250.0, 350.0]}},
        ],
    }


def write(folder: Path, r: dict) -> Path:
    folder.mkdir()
    (folder / "results.json").write_text(json.dumps(r))
    return folder


def test_a_verdict_that_differs_is_named_with_how_its_interval_moved(tmp_path):
    a = write(tmp_path / "a", results("Intel Xeon", True, "refutes", 4.0, 205.0))
    b = write(tmp_path / "b", results("AMD EPYC", False, "supports (no difference found)", -12.5, 150.0))
    cmp = report_kinds.main([str(a), str(b), "--out", str(tmp_path / "kinds.md")])
    assert cmp["kinds"] == ["Intel Xeon (AVX-512)", "AMD EPYC (AVX2)"]
    first, second = cmp["claims"]
    assert not first["agree"] and first["verdicts"] == ["refutes", "supports (no difference found)"]
    assert first["moved"] == ["episodes IQM difference [+4.0, +205.0] → [-12.5, +150.0] (ends moved -16.5, -55.0)"]
    assert second["agree"]
    page = (tmp_path / "kinds.md").read_text()
    assert "| A is about as good as B | refutes | supports (no difference found) | no |" in page
    assert "1 of 2 verdicts are the same on both kinds: *B solves* (partly supports)." in page
    assert "one set of seeds under two numerics, not twice the seeds" in page
    assert json.loads((tmp_path / "kinds.json").read_text())["claims"][0]["agree"] is False


def test_a_folder_without_results_or_machine_is_a_one_line_exit(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit, match="no results.json in"):
        report_kinds.load(tmp_path / "empty")
    r = results("x", False, "refutes", 0, 1)
    del r["machine"]
    with pytest.raises(SystemExit, match="names no machine"):
        report_kinds.load(write(tmp_path / "nomachine", r))
