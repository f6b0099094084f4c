"""Envs of the user's own: `module:EnvId-v0`, `module:ClassName`, classes and functions from
Python; and a run dir that names code tdrl must refuse to run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import yaml

import tdrl
from tdrl.cli import main
from tdrl.errors import UserError

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
TINY = ["--total-steps", "300", "--learning-starts", "100", "--quiet"]


@pytest.fixture(autouse=True)
def _examples_on_path(monkeypatch: pytest.MonkeyPatch):
    """`my_envs` importable, and every test starts as a fresh process would: not imported,
    Corridor-v0 not registered (so eval / resume must find it from the recorded string)."""
    monkeypatch.syspath_prepend(str(EXAMPLES))
    _forget_my_envs()
    yield
    _forget_my_envs()


def _forget_my_envs() -> None:
    sys.modules.pop("my_envs", None)
    for env_id in ("Corridor-v0", "local/make_corridor-v0", "local/LocalCorridor-v0"):
        gym.registry.pop(env_id, None)


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], *fragments: str):
    code, _, err = run_cli(capsys, *argv)
    assert code == 2, err
    assert err.startswith("tdrl: error: ") and err.count("\n") == 1, err
    for fragment in fragments:
        assert fragment in err, err


@pytest.mark.parametrize("env", ["my_envs:Corridor-v0", "my_envs:Corridor"])
def test_module_env_trains_evaluates_and_resumes_from_the_recorded_string(capsys, env: str):
    # an unregistered class has no time limit of its own: give it one
    limit = [] if env.endswith("-v0") else ["--env-kwargs", "max_episode_steps=20"]
    code, _, err = run_cli(capsys, "train", "dqn", "--env", env, "--run-dir", "r", *limit, *TINY)
    assert code == 0, err
    assert yaml.safe_load(Path("r/config.yaml").read_text())["env"] == env
    _forget_my_envs()  # as in a new process: only the run dir says where the env comes from
    code, out, err = run_cli(capsys, "eval", "r", "--episodes", "2", "--json")
    assert code == 0, err
    result = json.loads(out)
    assert result["env"] == env and result["episodes"] == 2
    _forget_my_envs()
    code, _, err = run_cli(capsys, "train", "--resume", "r", "--total-steps", "400", "--quiet")
    assert code == 0, err


def test_unregistered_class_has_no_time_limit_unless_given_one():
    from tdrl.envs import make_env

    env = make_env("my_envs:Corridor", max_episode_steps=7)
    env.reset(seed=0)
    truncations = [env.step(0)[3] for _ in range(7)]  # walking into the wall never terminates
    assert truncations == [False] * 6 + [True]


def test_python_api_records_an_importable_class_and_notes_a_local_one(capsys):
    import my_envs

    result = tdrl.train("dqn", env=my_envs.Corridor, total_steps=200, learning_starts=100,
                        progress=False, env_kwargs={"max_episode_steps": 20}, run_dir="a")
    assert result.config.env == "my_envs:Corridor"
    out = capsys.readouterr().out
    assert "note:" not in out  # importable: nothing the user has to do for eval / resume

    def make_corridor(**kwargs: Any) -> gym.Env:
        return gym.wrappers.TimeLimit(my_envs.Corridor(**kwargs), 20)

    result = tdrl.train("dqn", env=make_corridor, total_steps=200, learning_starts=100,
                        progress=False, run_dir="b")
    assert result.config.env == "local/make_corridor-v0"
    notes = [line for line in capsys.readouterr().out.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "local/make_corridor-v0" in notes[0] and "registered" in notes[0]
    assert tdrl.evaluate(result.run_dir, episodes=1)["length_mean"] <= 20  # same process: works


def test_an_env_instance_is_refused_with_the_way_out():
    with pytest.raises(UserError, match="not an env instance"):
        tdrl.train("dqn", env=gym.make("my_envs:Corridor-v0"), total_steps=100, progress=False)


class BadObservationEnv(gym.Env):
    """Returns float64 observations outside its float32 Box: check_env must refuse it."""

    observation_space = gym.spaces.Box(0.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return np.array([5.0, 5.0]), {}

    def step(self, action: int):
        return np.array([5.0, 5.0]), 0.0, True, False, {}


def test_an_env_that_breaks_the_gymnasium_api_is_one_line_and_leaves_no_run(capsys):
    assert_one_line_error(capsys, ["train", "dqn", "--env", f"{__name__}:BadObservationEnv",
                                   *TINY], "does not follow the Gymnasium API", "check_env")
    assert not Path("runs").exists()


def test_import_errors_are_one_line(capsys, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    (tmp_path / "broken_envs.py").write_text("raise RuntimeError('no licence file')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert_one_line_error(capsys, ["train", "dqn", "--env", "broken_envs:X-v0", *TINY],
                          "importing env module 'broken_envs' failed", "no licence file")
    assert_one_line_error(capsys, ["train", "dqn", "--env", "not_installed_envs:X-v0", *TINY],
                          "env module 'not_installed_envs' is not installed", "PYTHONPATH")
    assert_one_line_error(capsys, ["train", "dqn", "--env", "my_envs:Hallway-v0", *TINY],
                          "registers no env id 'Hallway-v0'")


# ---- a run dir is data: what it names is checked before anything is called -----------------


def watch_calls(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Records any call of the functions a hostile config might name (from here on: the
    training that made the run may use subprocess itself)."""
    seen: list[str] = []
    monkeypatch.setattr(os, "system", lambda *a, **k: seen.append("os.system"))
    monkeypatch.setattr(subprocess, "Popen", lambda *a, **k: seen.append("subprocess.Popen"))
    return seen


HOSTILE = ["subprocess:Popen", "os:system", "builtins:eval", "os.path:join", "../evil:Env"]


@pytest.mark.parametrize("env", HOSTILE)
def test_resume_refuses_a_config_that_names_code_that_is_not_an_env(capsys, monkeypatch, env: str):
    assert run_cli(capsys, "train", "q_iteration", "--run-dir", "r", "--quiet")[0] == 0
    config = yaml.safe_load(Path("r/config.yaml").read_text())
    Path("r/config.yaml").write_text(yaml.safe_dump({**config, "env": env}))
    calls = watch_calls(monkeypatch)
    code, _, err = run_cli(capsys, "train", "--resume", "r", "--total-steps", "50", "--quiet")
    assert code == 2 and err.count("\n") == 1, err
    assert "not a gymnasium.Env subclass" in err or "not a Python module name" in err, err
    assert calls == []


@pytest.mark.parametrize("env", HOSTILE)
def test_eval_refuses_a_checkpoint_that_names_code_that_is_not_an_env(capsys, monkeypatch, env: str):
    from tdrl import checkpoint

    assert run_cli(capsys, "train", "q_iteration", "--run-dir", "r", "--quiet")[0] == 0
    path = checkpoint.latest_checkpoint(Path("r/checkpoints"))
    payload = checkpoint.load(path)
    checkpoint.save(path, payload["algo"], payload["step"], payload["state"],
                    {**payload["config"], "env": env})
    calls = watch_calls(monkeypatch)
    code, _, err = run_cli(capsys, "eval", "r", "--episodes", "1")
    assert code == 2 and err.count("\n") == 1, err
    assert calls == []


def test_an_env_module_shipped_inside_the_run_dir_is_never_imported(capsys, monkeypatch):
    """`python -m tdrl eval .` from inside a handed-over run dir puts it on sys.path: a module
    the run dir brings along must still not run."""
    from tdrl import checkpoint

    assert run_cli(capsys, "train", "q_iteration", "--run-dir", "r", "--quiet")[0] == 0
    Path("r/evil_envs.py").write_text("open('ran', 'w').close()\n"
                                      "import gymnasium\nclass Env(gymnasium.Env): pass\n")
    monkeypatch.syspath_prepend(str(Path("r").resolve()))
    config = yaml.safe_load(Path("r/config.yaml").read_text())
    Path("r/config.yaml").write_text(yaml.safe_dump({**config, "env": "evil_envs:Env"}))
    path = checkpoint.latest_checkpoint(Path("r/checkpoints"))
    payload = checkpoint.load(path)
    checkpoint.save(path, payload["algo"], payload["step"], payload["state"],
                    {**payload["config"], "env": "evil_envs:Env"})
    assert_one_line_error(capsys, ["eval", "r", "--episodes", "1"],
                          "would be imported from the run directory")
    assert_one_line_error(capsys, ["train", "--resume", "r", "--quiet"],
                          "would be imported from the run directory")
    assert not Path("ran").exists() and "evil_envs" not in sys.modules


def test_a_recorded_env_module_that_is_not_installed_is_named(capsys):
    assert run_cli(capsys, "train", "q_iteration", "--run-dir", "r", "--quiet")[0] == 0
    config = yaml.safe_load(Path("r/config.yaml").read_text())
    Path("r/config.yaml").write_text(yaml.safe_dump({**config, "env": "lab_envs.maze:Maze-v3"}))
    assert_one_line_error(capsys, ["train", "--resume", "r", "--quiet"],
                          "env module 'lab_envs.maze' is not installed")


# ---- --env-kwargs values are YAML/JSON -----------------------------------------------------


def test_env_kwargs_take_a_list_value(capsys):
    code, _, err = run_cli(capsys, "train", "q_iteration", "--env", "tdrl/GridWorld-v0",
                           "--env-kwargs", "goal=[2,5],slip=0.1", "--run-dir", "g", "--quiet")
    assert code == 0, err
    assert yaml.safe_load(Path("g/config.yaml").read_text())["env_kwargs"] == {
        "goal": [2, 5], "slip": 0.1}
    env = gym.make("tdrl/GridWorld-v0", goal=[2, 5])
    assert env.unwrapped.goal == (2, 5)
