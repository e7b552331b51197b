"""`jaxlander plot --aggregate`: the curves over seeds, their values computed by hand from a
hand-written run directory (a grid of two learning rates), the band, the rules for stopped and
late seeds, the CSV beside the figure, and one-line errors."""

import csv
import json
import sys

import numpy as np
import pytest

pytest.importorskip("rliable")

from jaxlander import cli  # noqa: E402
from jaxlander.api.aggregate import aggregate_curves, configurations, seed_values  # noqa: E402

# lr=0.001: five seeds, each episode 10 env steps long, returns constant per seed so each seed's
# moving average is its constant: [0, 10, 20, 40, 1000]. Their IQM (25% trimmed from each end:
# one of five) is mean(10, 20, 40) = 23.33, their median 20, their mean 214. Seed 4 stops after 2
# episodes (steps 10, 20) and keeps 1000 to the end. Seed 3's first episode ends at step 25, so
# before it no point is drawn for lr=0.001.
# lr=0.01: two seeds whose moving averages change: seed 0 plays 0, 0, 60, 60 (mean of the last 100:
# 0, 0, 20, 30), seed 1 plays 10 throughout. The IQM of two trims nothing: their mean.
RUN = {  # (agent, seed, lr): [(env_steps, return), ...]
    (0, 0, "0.001"): [(10 * e, 0.0) for e in range(1, 11)],
    (1, 1, "0.001"): [(10 * e, 10.0) for e in range(1, 11)],
    (2, 2, "0.001"): [(10 * e, 20.0) for e in range(1, 11)],
    (3, 3, "0.001"): [(25, 40.0)] + [(25 + 10 * e, 40.0) for e in range(1, 8)],
    (4, 4, "0.001"): [(10, 1000.0), (20, 1000.0)],
    (5, 0, "0.01"): [(25, 0.0), (50, 0.0), (75, 60.0), (100, 60.0)],
    (6, 1, "0.01"): [(20 * e, 10.0) for e in range(1, 6)],
}


def write_run(run, rows=RUN, threshold=475.0):
    run.mkdir()
    lines = ["agent,seed,lr,episode,env_steps,return,length,epsilon,wall_s"]
    for (agent, seed, lr), episodes in rows.items():
        for e, (steps, ret) in enumerate(episodes, 1):
            lines.append(f"{agent},{seed},{lr},{e},{steps},{ret},10,0.5,0.1")
    (run / "episodes.csv").write_text("\n".join(lines) + "\n")
    (run / "config.json").write_text(json.dumps({"solved_threshold": threshold}))
    return run


def by_label(curves):
    return {c.label: c for c in curves}


def test_configurations_are_the_agents_that_differ_only_by_seed(tmp_path):
    groups = configurations([write_run(tmp_path / "grid")])
    assert list(groups) == ["lr=0.001", "lr=0.01"]
    assert [len(series) for _, series in groups.values()] == [5, 2]
    assert groups["lr=0.001"][0] == 475.0  # the run's own threshold
    two = configurations([write_run(tmp_path / "a"), write_run(tmp_path / "b")])
    assert list(two) == ["a lr=0.001", "a lr=0.01", "b lr=0.001", "b lr=0.01"]


def test_a_seed_holds_its_last_value_and_has_none_before_its_first_episode():
    series = [(np.array([10, 20]), np.array([1000.0, 1000.0])), (np.array([25, 35]), np.array([0.0, 60.0]))]
    values = seed_values(series, np.array([5, 10, 24, 25, 35, 90]), "steps")
    np.testing.assert_array_equal(values[0], [np.nan, 1000, 1000, 1000, 1000, 1000])
    np.testing.assert_array_equal(values[1], [np.nan, np.nan, np.nan, 0, 30, 30])
    by_episode = seed_values(series, np.array([1, 2, 3]), "episodes")
    np.testing.assert_array_equal(by_episode, [[1000, 1000, 1000], [0, 30, 30]])


def test_iqm_and_median_over_env_steps_by_hand(tmp_path):
    run = write_run(tmp_path / "grid")
    iqm = by_label(aggregate_curves([run], "iqm", "steps", points=10, reps=200))
    np.testing.assert_array_equal(iqm["lr=0.001"].x, np.arange(10, 101, 10))
    a = iqm["lr=0.001"]
    assert np.isnan(a.value[:2]).all()  # seed 3's first episode ends at 25
    np.testing.assert_allclose(a.value[2:], (10 + 20 + 40) / 3)
    assert a.seeds == 5 and a.threshold == 475.0
    b = iqm["lr=0.01"]  # seed 0's mean of the last 100: - (x 10, 20), 0 (30..70), 20 (80, 90), 30 (100)
    assert np.isnan(b.value[:2]).all()
    np.testing.assert_allclose(b.value[2:], [5, 5, 5, 5, 5, 15, 15, 20])
    median = by_label(aggregate_curves([run], "median", "steps", points=10, reps=200))
    np.testing.assert_allclose(median["lr=0.001"].value[2:], 20.0)
    np.testing.assert_allclose(median["lr=0.01"].value[2:], [5, 5, 5, 5, 5, 15, 15, 20])


def test_the_band_holds_the_value_and_is_empty_for_identical_seeds(tmp_path):
    same = {(i, i, "0.001"): [(10 * e, 7.0) for e in range(1, 5)] for i in range(4)}
    run = write_run(tmp_path / "same", rows={**same, **{k: v for k, v in RUN.items() if k[2] == "0.01"}})
    curves = by_label(aggregate_curves([run], points=4, reps=300))
    flat = curves["lr=0.001"]
    np.testing.assert_array_equal(flat.value, 7.0)
    np.testing.assert_array_equal(flat.low, 7.0)
    np.testing.assert_array_equal(flat.high, 7.0)
    varied = curves["lr=0.01"]
    drawn = ~np.isnan(varied.value)
    assert (varied.low[drawn] <= varied.value[drawn]).all() and (varied.value[drawn] <= varied.high[drawn]).all()
    assert (varied.high[drawn] > varied.low[drawn]).any()  # the seeds differ, so the band has width
    again = by_label(aggregate_curves([run], points=4, reps=300))["lr=0.01"]
    np.testing.assert_array_equal(again.low, varied.low)  # the same band every time


def test_over_episodes(tmp_path):
    curves = by_label(aggregate_curves([write_run(tmp_path / "grid")], axis="episodes", points=10, reps=200))
    a = curves["lr=0.001"]
    np.testing.assert_array_equal(a.x, np.arange(1, 11))
    np.testing.assert_allclose(a.value, (10 + 20 + 40) / 3)  # every seed has its first episode at x=1
    np.testing.assert_allclose(curves["lr=0.01"].value, [5, 5, 15, 20, 20, 20, 20, 20, 20, 20])


def test_cli_writes_the_figure_and_its_values(tmp_path):
    run = write_run(tmp_path / "grid")
    out = tmp_path / "figs" / "agg.png"
    assert cli.main(["plot", str(run), "--aggregate", "--out", str(out), "--points", "10", "--reps", "200"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader(open(out.with_suffix(".csv"))))
    assert {r["label"] for r in rows} == {"lr=0.001", "lr=0.01"}
    a = [r for r in rows if r["label"] == "lr=0.001"]
    assert [r["x"] for r in a] == [str(x) for x in range(30, 101, 10)]  # no rows where a seed has no value
    assert all(abs(float(r["iqm"]) - 70 / 3) < 1e-4 and r["seeds"] == "5" for r in a)


@pytest.mark.parametrize(
    "args, words",
    [
        (["--stat", "mean"], "invalid choice: 'mean'"),
        (["--points", "1"], "--points must be >= 2"),
    ],
)
def test_bad_flags_are_one_line(tmp_path, capsys, args, words):
    run = write_run(tmp_path / "grid")
    code = cli.main(["plot", str(run), "--aggregate", "--out", str(tmp_path / "f.png"), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and words in err[-1]


def test_without_rliable_it_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rliable", None)
    code = cli.main(["plot", str(write_run(tmp_path / "grid")), "--aggregate", "--out", str(tmp_path / "f.png")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "jaxlander[experiments]" in err
    assert not (tmp_path / "f.png").exists()
