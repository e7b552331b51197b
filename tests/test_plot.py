"""Figures: the moving average by hand, reading episodes.csv, writing a PNG, and the arrays of a
multi-seed study (seed curves, their median, episodes to solve) from a hand-made run directory."""

import matplotlib.collections
import matplotlib.figure
import numpy as np
import pytest

from jaxlander.api.plot import moving_average, plot_runs, plot_study, read_episodes, study_curves


def test_moving_average():
    np.testing.assert_allclose(moving_average([1, 2, 3, 4, 5], window=2), [1, 1.5, 2.5, 3.5, 4.5])
    np.testing.assert_allclose(moving_average([2, 4, 9], window=100), [2, 3, 5])
    np.testing.assert_allclose(moving_average([3.0], window=1), [3.0])


def write_episodes(run, rows):
    run.mkdir()
    lines = ["agent,seed,episode,env_steps,return,length,epsilon,wall_s"]
    lines += [f"{a},{s},{e},{10 * e},{r},10,0.5,0.1" for a, s, e, r in rows]
    (run / "episodes.csv").write_text("\n".join(lines) + "\n")


def test_read_and_plot(tmp_path):
    run = tmp_path / "run"
    write_episodes(run, [(0, 7, 1, 1.5), (1, 9, 1, -2.0), (0, 7, 2, 3.0)])
    series = read_episodes(run)
    assert set(series) == {(0, 7), (1, 9)}
    np.testing.assert_array_equal(series[(0, 7)], [1.5, 3.0])
    out = plot_runs([run], tmp_path / "figs" / "f.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="episodes.csv"):
        read_episodes(tmp_path)
    run = tmp_path / "empty"
    write_episodes(run, [])
    with pytest.raises(FileNotFoundError, match="no episodes"):
        plot_runs([run], tmp_path / "f.png")


# ---- a study: two configurations, returns chosen so each rule of the median shows ----------------

# Config A, three seeds that stop at different episodes. Moving averages [0, 15, 30], [10, 15] and [4].
# The median holds a stopped seed at its last value: [4, 15, 15]; padding with zeros would end at 0,
# a mean would start at 4.67, a median of only the seeds still running would end at 30.
# Config B: seed 3 plays 150 episodes (0 for 50, then 1: its 100-episode mean is 0.5 at episode 100
# and 1 at 150, a mean over all episodes would be 0.67), seed 4 two (-2, -4), seed 5 none (dropped).
STUDY_AGENTS = {0: ("A", 0), 1: ("A", 1), 2: ("A", 2), 3: ("B", 3), 4: ("B", 4), 5: ("B", 5)}
STUDY_RETURNS = {0: [0, 30, 60], 1: [10, 20], 2: [4], 3: [0] * 50 + [1] * 100, 4: [-2, -4], 5: []}
STUDY_SOLVED = {"A": [3, None, 1], "B": [None, None, None]}
CAP = 40


@pytest.fixture
def study(tmp_path):
    """(groups, solved_episodes) of plot_study, read back from a hand-written run directory."""
    run = tmp_path / "run"
    rows = [(a, STUDY_AGENTS[a][1], e + 1, r) for a, returns in STUDY_RETURNS.items() for e, r in enumerate(returns)]
    write_episodes(run, rows)
    series = read_episodes(run)
    groups = {"A": [], "B": []}
    for agent, (label, seed) in STUDY_AGENTS.items():
        groups[label].append(series.get((agent, seed), np.array([])))
    return groups, STUDY_SOLVED


def test_study_curves_values(study):
    curves = study_curves(*study)
    assert curves.labels == ["A", "B"]
    a, b = curves.seed_curves["A"], curves.seed_curves["B"]
    for got, want in zip(a, [[0, 15, 30], [10, 15], [4]], strict=True):
        np.testing.assert_allclose(got, want)
    np.testing.assert_allclose(curves.medians["A"], [4, 15, 15])
    assert len(b) == 2  # the seed without episodes is left out
    assert (b[0][99], b[0][149]) == (0.5, 1.0)  # a 100-episode window
    # Two seeds: the median is their mean. Seed 4 is -2, then -3 from episode 2 on; seed 3 is 0 until
    # episode 50, then (k - 50) ones among the last min(k, 100) episodes at episode k.
    k = np.arange(51, 151)
    want_b = np.concatenate([[-1.0], np.full(49, -1.5), ((k - 50) / np.minimum(k, 100) - 3) / 2])
    np.testing.assert_allclose(curves.medians["B"], want_b)
    np.testing.assert_array_equal(curves.solved["A"], [3, 1])
    assert curves.solved["B"].shape == (0,)
    assert curves.unsolved == {"A": 1, "B": 3}
    assert curves.last_solve == 3


def test_plot_study_draws_the_study_curves(study, tmp_path, monkeypatch):
    """Each figure's lines and points are the arrays of study_curves, read back from the figures."""
    figures, save = {}, matplotlib.figure.Figure.savefig

    def keep(fig, path, **kw):
        figures[path.name] = fig
        save(fig, path, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    paths = plot_study(*study, tmp_path / "figs", cap=CAP)
    assert [p.name for p in paths] == ["returns_per_config.png", "moving_averages.png", "episodes_to_solve.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
    curves = study_curves(*study)

    panels = figures["returns_per_config.png"].axes
    for ax, label in zip(panels, curves.labels):
        assert ax.get_title() == label
        drawn = [line for line in ax.lines if len(line.get_ydata()) and line.get_linestyle() == "-"]
        expected = curves.seed_curves[label] + [curves.medians[label]]  # faint seeds, then the bold median
        assert len(drawn) == len(expected)
        for line, y in zip(drawn, expected):
            np.testing.assert_array_equal(line.get_xdata(), np.arange(1, len(y) + 1))
            np.testing.assert_array_equal(line.get_ydata(), y)

    (overlay,) = figures["moving_averages.png"].axes
    medians = [line.get_ydata() for line in overlay.lines if line.get_label() in curves.labels]
    for y, label in zip(medians, curves.labels, strict=True):
        np.testing.assert_array_equal(y, curves.medians[label])
    assert overlay.get_xlim() == pytest.approx((0, 3 * 1.05))  # the last solve, episode 3

    (points,) = figures["episodes_to_solve.png"].axes
    scatters = [c for c in points.collections if isinstance(c, matplotlib.collections.PathCollection)]
    ys = np.concatenate([c.get_offsets()[:, 1] for c in scatters])
    np.testing.assert_array_equal(np.sort(ys), [1, 3, CAP, CAP, CAP, CAP])  # 2 solved, 4 unsolved at the cap
    bars = [
        s for c in points.collections if isinstance(c, matplotlib.collections.LineCollection) for s in c.get_segments()
    ]
    assert [tuple(s[:, 1]) for s in bars] == [(2.0, 2.0)]  # the median of A's solved seeds; B has none
