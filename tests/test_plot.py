"""Figures: the moving average by hand, reading episodes.csv, writing a PNG."""

import numpy as np
import pytest

from jaxlander.plot import moving_average, plot_runs, read_episodes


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
