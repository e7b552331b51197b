"""Videos during training: `jaxlander train --capture-video [--video-every N] [--video-agents A ...]`.

Every N episodes of agent 0 (or of each agent listed), `VideoRecorder` plays one greedy episode
with that agent's current params on a render env of its own and writes it to
RUN_DIR/videos/agent<a>-ep<k>.mp4, k the training episode just ended (from 1). Greedy, because a
video answers "what has the agent learned by episode k" (early on ε is near 1), and it then needs
no random key.

Recording never changes training: it is a callbacks.Callback that reads a host copy of the params
(RunView.params), resets its env from a seed stream of its own (3; training uses 0, evaluation 1,
`evaluate --video` 2) and draws nothing from the agents' keys; a resume rewrites the replayed
episodes' videos identically. Encoding needs the `[video]` extra (imageio, imageio-ffmpeg)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from jaxlander.api.trained import Policy
from jaxlander.config import Config, members
from jaxlander.envs.recipe import EnvRecipe
from jaxlander.envs.vector import check_env
from jaxlander.errors import MissingDependency
from jaxlander.algorithms import registry
from jaxlander.runtime.callbacks import Callback
from jaxlander.runtime.episodes import record_video

VIDEO_STREAM = 3  # reset-seed stream of the training videos (see envs.env_seeds)
DEFAULT_EVERY = 100  # as --video-every's help says (cli/parser.py)
NEEDS = "--capture-video needs imageio and imageio-ffmpeg: pip install 'jaxlander[video]'"


def require() -> None:
    """Raise MissingDependency (one line, naming the extra) unless mp4s can be written."""
    try:
        import imageio  # noqa: F401
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise MissingDependency(NEEDS) from None


def video_seed(agent_seed: int, episode: int) -> int:
    """The render env's reset seed for the video after `episode` of the agent seeded `agent_seed`
    (as envs.env_seeds derives its seeds, on a stream of its own)."""
    return int(np.random.SeedSequence([int(agent_seed), int(episode), VIDEO_STREAM]).generate_state(1)[0])


class VideoRecorder(Callback):
    """Records a greedy episode of each agent in `agents` after every `every`-th of its episodes."""

    def __init__(self, config: Config, run_dir, every: int = DEFAULT_EVERY, agents=(0,)):
        require()
        n = len(members(config))
        if every < 1:
            raise ValueError(f"--video-every must be >= 1, got {every}")
        bad = [a for a in agents if not 0 <= a < n]
        if bad or not agents:
            raise ValueError(f"--video-agents must be agents 0 to {n - 1} of this run, got {list(agents)}")
        self.config, self.dir, self.every, self.agents = config, Path(run_dir) / "videos", every, set(agents)
        self._policies: dict = {}  # agent -> trained.Policy, built once so its forward pass compiles once

    def _policy(self, agent: int):
        if agent not in self._policies:
            spec = check_env(EnvRecipe.of(self.config))
            net = registry.build(self.config, spec.obs_dim, spec.num_actions)
            self._policies[agent] = Policy(net, None, spec, members(self.config)[agent], agent, "training")
        return self._policies[agent]

    def path(self, agent: int, episode: int) -> Path:
        return self.dir / f"agent{agent}-ep{episode}.mp4"

    def on_episode(self, run, episode) -> None:
        if episode.agent not in self.agents or episode.episode % self.every:
            return
        policy = self._policy(episode.agent)
        policy.params = run.params(episode.agent)
        self.dir.mkdir(parents=True, exist_ok=True)
        final = self.path(episode.agent, episode.episode)
        part = final.with_name(final.stem + ".part.mp4")  # a kill mid-write leaves no truncated mp4
        record_video(policy, part, reset_seed=video_seed(episode.seed, episode.episode))
        os.replace(part, final)
