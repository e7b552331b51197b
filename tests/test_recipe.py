"""Your own env (envs/recipe.py): --env-import, MODULE:Id from the working directory, --env-kwargs,
--env-fn and train(config, env_fn=...); evaluate, --resume and load_policy rebuild the same env,
and a missing module is one line with exit 2, for `evaluate` too."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from support import pinned_config

import jaxlander
from jaxlander import cli
from jaxlander.config import Config, ConfigError, validate
from jaxlander.config.files import read_config_file
from jaxlander.envs import recipe
from jaxlander.envs.recipe import EnvRecipe, fn_name
from jaxlander.envs.vector import check_env, make_vector_env
from jaxlander.errors import EnvError

SIGN_MODULE = textwrap.dedent('''
    """A user's env: observe a sign, pick the matching action (reward 1), `length` steps."""
    import gymnasium as gym
    import numpy as np


    class Sign(gym.Env):
        def __init__(self, length=10):
            self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
            self.action_space = gym.spaces.Discrete(2)
            self.length = length

        def _obs(self):
            self.s = int(self.np_random.integers(2))
            return np.array([1.0 if self.s else -1.0, 0.0], np.float32)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.t = 0
            return self._obs(), {}

        def step(self, action):
            reward = float(int(action) == self.s)
            self.t += 1
            return self._obs(), reward, False, self.t >= self.length, {}


    class Doubled(gym.RewardWrapper):
        def reward(self, reward):
            return 2.0 * reward


    def make_doubled(length=10):
        """The env with a wrapper: what --env-fn is for."""
        return Doubled(Sign(length))


    gym.register("Sign-v0", entry_point=Sign, reward_threshold=9.0)
''')


@pytest.fixture
def sign_dir(tmp_path, monkeypatch):
    """A working directory holding the user's module `signenv`, not on sys.path."""
    work = tmp_path / "work"
    work.mkdir()
    (work / "signenv.py").write_text(SIGN_MODULE)
    monkeypatch.chdir(work)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(work))])
    yield work
    sys.modules.pop("signenv", None)
    gym.registry.pop("Sign-v0", None)


def tiny(**changes) -> Config:
    return pinned_config(
        env_id="Sign-v0", total_steps=300, learning_starts=64, buffer_size=1_000, hidden=(8,), **changes
    )


def episodes(run_dir: Path) -> list:
    """episodes.csv's rows without their wall-clock column."""
    return [r.rsplit(",", 1)[0] for r in (run_dir / "episodes.csv").read_text().splitlines()[1:]]


# ---- the recipe --------------------------------------------------------------------------------


def test_env_kwargs_are_canonical_json_and_a_dict_in_config_json():
    a = Config(env_kwargs={"b": 1, "a": [1, 2]})
    b = Config(env_kwargs='{"a": [1, 2], "b": 1}')
    assert a == b and hash(a) == hash(b)
    assert a.env_kwargs_dict == {"a": [1, 2], "b": 1}
    assert a.to_dict()["env_kwargs"] == {"a": [1, 2], "b": 1}
    assert Config.from_dict(a.to_dict()) == a
    assert Config().to_dict()["env_kwargs"] == {} and Config().env_imports == ()


@pytest.mark.parametrize(
    "changes, fragment",
    [
        (dict(env_kwargs="{not json"), "--env-kwargs must be a JSON object"),
        (dict(env_kwargs="[1, 2]"), "--env-kwargs must be a JSON object"),
        (dict(env_imports=("my-module",)), "--env-import"),
        (dict(env_fn="no_colon"), "--env-fn must be MODULE:FUNCTION"),
    ],
)
def test_bad_recipes_are_one_line(changes, fragment):
    with pytest.raises(ConfigError, match=fragment):
        validate(Config(**changes))


def test_an_experiment_file_takes_env_kwargs_as_a_table(tmp_path):
    path = tmp_path / "exp.toml"
    path.write_text('env-id = "Sign-v0"\nenv-imports = ["signenv"]\n[env-kwargs]\nlength = 3\n')
    fields = read_config_file(path)
    assert fields["env_imports"] == ("signenv",)
    assert Config(**{k: v for k, v in fields.items()}).env_kwargs_dict == {"length": 3}


def test_env_import_and_kwargs_make_the_users_env(sign_dir):
    recipe = EnvRecipe("Sign-v0", kwargs='{"length": 3}', imports=("signenv",))
    spec = check_env(recipe)
    assert (spec.obs_dim, spec.num_actions, spec.reward_threshold) == (2, 2, 9.0)
    envs = make_vector_env(recipe, 2)
    try:
        envs.reset(seed=0)
        for t in range(3):
            _, _, term, trunc, _ = envs.step(np.zeros(2, np.int64))
        assert trunc.all()  # length 3 reached the env
    finally:
        envs.close()


def test_module_colon_id_is_found_in_the_working_directory(sign_dir):
    assert check_env("signenv:Sign-v0").num_actions == 2


def test_a_missing_module_is_one_line_naming_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(
        EnvError,
        match=r"cannot import 'nosuchmodule' \(--env-import\): no module named "
        r"'nosuchmodule' in the working directory",
    ):
        check_env(EnvRecipe("Sign-v0", imports=("nosuchmodule",)))


def test_an_unregistered_id_hints_at_env_import():
    with pytest.raises(EnvError, match="--env-import MODULE"):
        check_env("Sign-v0")


# ---- the library ---------------------------------------------------------------------------------


@pytest.mark.slow  # trains a run: the full tier
def test_train_with_env_fn_and_wrappers_resume_and_load_policy(sign_dir, tmp_path):
    signenv = recipe.import_module("signenv", "the test")  # from the working directory, as train would

    run = tmp_path / "run"
    result = jaxlander.train(tiny(env_kwargs={"length": 5}), out=run, env_fn=signenv.make_doubled)
    saved = json.loads((run / "config.json").read_text())
    assert saved["env_fn"] == "signenv:make_doubled" and saved["env_kwargs"] == {"length": 5}
    rows = [r.split(",") for r in episodes(run)]
    assert {int(r[5]) for r in rows} == {5}  # every episode as long as the kwargs say
    assert all(float(r[4]) % 2 == 0 for r in rows)  # the wrapper doubled every reward
    assert result.summary["agents"][0]["env_steps"] == 300
    policy = jaxlander.load_policy(run)
    assert policy(np.array([1.0, 0.0], np.float32)) in (0, 1)
    with pytest.raises(jaxlander.ConfigError, match="differs from the run's"):
        jaxlander.resume(run, env_fn=lambda **kw: signenv.Sign(**kw))


@pytest.mark.slow  # trains a run: the full tier
def test_a_notebook_env_fn_trains_and_another_process_says_what_to_do(sign_dir, tmp_path):
    signenv = recipe.import_module("signenv", "the test")  # from the working directory, as train would

    run = tmp_path / "run"
    jaxlander.train(tiny(), out=run, env_fn=lambda **kw: signenv.Sign(**kw))  # a lambda: not importable
    name = json.loads((run / "config.json").read_text())["env_fn"]
    assert name.endswith(".<locals>.<lambda>")
    recipe._CALLABLES.pop(name)  # as in another process
    with pytest.raises(EnvError, match="pass env_fn= to resume again"):
        recipe.resolve_fn(name)


# ---- the command line ----------------------------------------------------------------------------


def console_script() -> list:
    """The installed `jaxlander` script: its sys.path starts with its bin directory, not the working
    directory (which `python -m` would add)."""
    script = Path(sys.executable).parent / "jaxlander"
    if not script.is_file():
        pytest.skip("no jaxlander console script next to this Python (pip install -e .)")
    return [str(script)]


def run_script(*args, cwd):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run(
        console_script() + [str(a) for a in args], capture_output=True, text=True, timeout=300, cwd=cwd, env=env
    )


@pytest.mark.slow  # three processes, one of them training (~20 s)
def test_cli_env_import_train_evaluate_and_missing_module(tmp_path):
    work, elsewhere = tmp_path / "work", tmp_path / "elsewhere"
    work.mkdir(), elsewhere.mkdir()
    (work / "signenv.py").write_text(SIGN_MODULE)
    run = tmp_path / "run"
    p = run_script(
        "train",
        "--env-id",
        "Sign-v0",
        "--env-import",
        "signenv",
        "--env-kwargs",
        '{"length": 4}',
        "--total-steps",
        200,
        "--learning-starts",
        64,
        "--buffer-size",
        1000,
        "--hidden",
        8,
        "--eval-episodes",
        2,
        "--out",
        run,
        "--no-progress",
        cwd=work,
    )  # with the env worker
    assert p.returncode == 0, p.stderr
    assert {r.split(",")[5] for r in episodes(run)} == {"4"}
    p = run_script("evaluate", run, "--episodes", 2, cwd=work)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["mean"] <= 4
    p = run_script("evaluate", run, "--episodes", 2, cwd=elsewhere)
    assert p.returncode == 2
    assert p.stderr.splitlines() == [
        f"jaxlander: error: cannot import 'signenv' (--env-import): no module named "
        f"'signenv' in the working directory ({elsewhere}) or on PYTHONPATH"
    ]
    p = run_script("train", "--env-id", "Sign-v0", "--out", tmp_path / "r2", "--no-progress", cwd=work)
    assert p.returncode == 2 and len(p.stderr.splitlines()) == 1 and "--env-import MODULE" in p.stderr, p.stderr


@pytest.mark.slow
def test_cli_module_colon_id_env_fn_resume_and_plot(tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    (work / "signenv.py").write_text(SIGN_MODULE)
    run = tmp_path / "run"
    common = [
        "--total-steps",
        400,
        "--learning-starts",
        64,
        "--buffer-size",
        1000,
        "--hidden",
        8,
        "--eval-episodes",
        2,
        "--no-progress",
    ]
    p = run_script(
        "train",
        "--env-id",
        "signenv:Sign-v0",
        "--env-fn",
        "signenv:make_doubled",
        *common,
        "--checkpoint-every",
        200,
        "--out",
        run,
        cwd=work,
    )
    assert p.returncode == 0, p.stderr
    assert all(float(r.split(",")[4]) % 2 == 0 for r in episodes(run))
    (run / "summary.json").unlink()  # rewind to the middle checkpoint and resume: the same rows
    before = episodes(run)
    import shutil

    shutil.rmtree(run / "checkpoints" / "ckpt-000000000400")
    p = run_script("train", "--resume", run, "--no-progress", cwd=work)
    assert p.returncode == 0, p.stderr
    assert episodes(run) == before
    p = run_script("plot", run, "--out", tmp_path / "fig.png", cwd=work)
    assert p.returncode == 0, p.stderr


def test_fn_name():
    assert fn_name(test_fn_name) == "test_recipe:test_fn_name"


def test_the_cli_has_the_env_flags(capsys):
    code = cli.main(
        [
            "train",
            "--env-id",
            "Sign-v0",
            "--env-import",
            "a",
            "--env-import",
            "b.c",
            "--env-kwargs",
            '{"x": 1}',
            "--print-config",
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    assert 'env_imports = ["a", "b.c"]' in out and "env_kwargs = { x = 1 }" in out.replace('"x"', "x")
