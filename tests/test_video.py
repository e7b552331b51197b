"""--capture-video: greedy episodes of chosen agents every N episodes, as RUN_DIR/videos/agent<a>-ep<k>.mp4,
without changing a bit of training; bad video flags and a missing [video] extra are one-line errors."""

import csv
import sys
import warnings

import numpy as np
import pytest
from support import pinned_config

from jaxlander import Callback, cli
from jaxlander.api.training import train
from jaxlander.api.video import VideoRecorder
from jaxlander.config import Execution

pytestmark = pytest.mark.slow  # training runs that film episodes

CFG = pinned_config(
    env_id="CartPole-v1",
    buffer_size=2000,
    learning_starts=100,
    batch_size=32,
    hidden=(16,),
    seeds=(0, 1),
    total_steps=400,
    log_every=200,
    eval_episodes=2,
    stop_when_solved=False,
)
FINAL_CHECKPOINT_ONLY = Execution(checkpoint_every=0)
TINY = [
    "--env-id",
    "CartPole-v1",
    "--preset",
    "report",
    "--buffer-size",
    "500",
    "--hidden",
    "8",
    "--total-steps",
    "100",
    "--seeds",
    "0",
    "1",
    "--no-progress",
    "--no-pin-cpu",
    "--no-env-worker",
]


def episodes_without_wall(run):
    """episodes.csv without its wall_s column (the only one that differs between two runs)."""
    with open(run / "episodes.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0][-1] == "wall_s"
    return [r[:-1] for r in rows]


class ParamsLog(Callback):
    """Keeps agent 1's params at each of its episodes, and a copy taken at once."""

    def __init__(self):
        self.kept, self.copies = [], []

    def on_episode(self, run, episode):
        if episode.agent == 1:
            p = run.params(1)
            self.kept.append(p)
            self.copies.append(np.array(p, copy=True))


def test_recording_leaves_training_unchanged_and_writes_the_named_videos(tmp_path):
    import imageio.v2 as imageio

    plain = train(CFG, out=tmp_path / "plain", execution=FINAL_CHECKPOINT_ONLY)
    videos = VideoRecorder(CFG, tmp_path / "video", every=4, agents=(0, 1))
    params = ParamsLog()
    filmed = train(CFG, out=tmp_path / "video", callbacks=[videos, params], execution=FINAL_CHECKPOINT_ONLY)

    assert episodes_without_wall(tmp_path / "plain") == episodes_without_wall(tmp_path / "video")
    for a, b in zip(plain.summary["agents"], filmed.summary["agents"]):
        assert a["eval_mean"] == b["eval_mean"] and a["final_mean100"] == b["final_mean100"]
    assert np.array_equal(plain.state.params, filmed.state.params)

    episodes = {a["agent"]: a["episodes"] for a in filmed.summary["agents"]}
    want = {f"agent{a}-ep{k}.mp4" for a in (0, 1) for k in range(4, episodes[a] + 1, 4)}
    assert len(want) >= 4
    assert {p.name for p in (tmp_path / "video" / "videos").iterdir()} == want
    with warnings.catch_warnings():  # reading spawns ffmpeg: fork then exec, not the fork JAX warns of
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        frames = imageio.mimread(tmp_path / "video" / "videos" / "agent0-ep4.mp4")
    assert len(frames) >= 2 and frames[0].shape == (400, 600, 3)  # reset frame + one per step

    # RunView.params: host copies that later (donated) training steps leave as they were.
    assert len(params.kept) == episodes[1]
    assert all(np.array_equal(k, c) for k, c in zip(params.kept, params.copies))
    assert not np.array_equal(params.kept[0], params.kept[-1])  # and they are the current params


def assert_one_line_error(capsys, argv, fragment):
    code = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("jaxlander: error:") and fragment in err, err


@pytest.mark.parametrize(
    "flags, fragment",
    [
        (["--capture-video", "--video-every", "0"], "--video-every must be >= 1, got 0"),
        (["--capture-video", "--video-agents", "2"], "--video-agents must be agents 0 to 1 of this run, got [2]"),
        (["--video-every", "5"], "--video-every only applies with --capture-video"),
    ],
)
def test_bad_video_flags_are_one_line_errors(tmp_path, capsys, flags, fragment):
    assert_one_line_error(capsys, ["train", *TINY, *flags, "--out", tmp_path / "run"], fragment)
    assert not (tmp_path / "run").exists()


def test_capture_video_without_the_extra_names_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import raises ImportError, as when absent
    assert_one_line_error(
        capsys, ["train", *TINY, "--capture-video", "--out", tmp_path / "run"], "pip install 'jaxlander[video]'"
    )
    assert not (tmp_path / "run").exists()


def test_capture_video_flag_films_agent_0_every_n_episodes(tmp_path, capsys):
    run = tmp_path / "run"
    assert (
        cli.main(["train", *TINY, "--eval-episodes", "0", "--capture-video", "--video-every", "2", "--out", str(run)])
        == 0
    ), capsys.readouterr().err
    with open(run / "episodes.csv", newline="") as f:
        episodes = sum(1 for r in csv.DictReader(f) if r["agent"] == "0")
    assert episodes >= 2
    assert sorted(p.name for p in (run / "videos").iterdir()) == sorted(
        f"agent0-ep{k}.mp4" for k in range(2, episodes + 1, 2)
    )
