"""`--video` out of the box: pygame for classic control, a headless GL backend for MuJoCo, and
short recordings of CartPole, Pendulum, HalfCheetah, Pong and the grasp env."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from tdrl import video
from tdrl.cli import main
from tdrl.errors import UserError

pytest.importorskip("moviepy", reason="videos are written through moviepy (the video extra)")


@pytest.fixture
def headless(monkeypatch: pytest.MonkeyPatch) -> None:
    """No display and no MUJOCO_GL: the case a server or CI is in. Whatever tdrl then sets
    (MUJOCO_GL, PYOPENGL_PLATFORM) is undone after the test."""
    for name in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    for name in ("MUJOCO_GL", "PYOPENGL_PLATFORM"):
        monkeypatch.setenv(name, "")  # recorded first, so that undo restores the original
        monkeypatch.delenv(name)
    monkeypatch.setattr(video.sys, "platform", "linux")


def _frames_in(path: Path) -> int:
    import imageio.v3 as iio

    return sum(1 for _ in iio.imiter(path))


def _random_policy(space: gym.Space, seed: int = 0):
    space.seed(seed)
    return lambda obs: space.sample()


def test_cartpole_video_through_tdrl_eval(capsys) -> None:
    pytest.importorskip("pygame", reason="classic-control rendering needs pygame (video extra)")
    assert main(["train", "dqn", "--env", "CartPole-v1", "--total-steps", "200",
                 "--learning-starts", "100", "--run-dir", "r", "--quiet", "--no-preset"]) == 0
    assert main(["eval", "r", "--episodes", "1", "--video", "clips"]) == 0
    clips = list(Path("clips").glob("*.mp4"))
    assert len(clips) == 1 and _frames_in(clips[0]) > 1


def test_pendulum_video() -> None:
    pytest.importorskip("pygame", reason="classic-control rendering needs pygame (video extra)")
    policy = _random_policy(gym.spaces.Box(-2.0, 2.0, (1,), np.float32))
    clips = video.record_episodes("Pendulum-v1", policy, "clips", max_episode_steps=12)
    assert len(clips) == 1 and _frames_in(clips[0]) >= 12


def test_halfcheetah_video_without_a_display(headless) -> None:
    if importlib.util.find_spec("mujoco") is None:
        pytest.skip("MuJoCo is not installed (the mujoco extra)")
    if video._first_working_backend() is None:
        pytest.skip("no headless OpenGL here: apt-get install libegl1 (or libosmesa6)")
    policy = _random_policy(gym.spaces.Box(-1.0, 1.0, (6,), np.float32))
    clips = video.record_episodes("HalfCheetah-v5", policy, "clips", max_episode_steps=8,
                                  width=64, height=64)
    assert video.select_gl_backend() in ("egl", "osmesa")
    assert len(clips) == 1 and _frames_in(clips[0]) >= 8


def test_pong_video() -> None:
    pytest.importorskip("ale_py", reason="Atari needs the atari extra")
    clips = video.record_episodes("ALE/Pong-v5", _random_policy(gym.spaces.Discrete(6)), "clips",
                                  max_episode_steps=10)
    assert len(clips) == 1 and _frames_in(clips[0]) >= 10


def test_grasp_env_video() -> None:
    pytest.importorskip("pybullet", reason="the grasp env needs the grasp extra")
    policy = _random_policy(gym.spaces.Box(-1.0, 1.0, (6,), np.float32))
    clips = video.record_episodes("tdrl/PandaGrasp-v0", policy, "clips", max_episode_steps=3)
    assert len(clips) == 1 and _frames_in(clips[0]) >= 3


# ---- choosing the backend ----------------------------------------------------------------


def test_egl_first_then_osmesa_and_none_without_either(headless, monkeypatch) -> None:
    if importlib.util.find_spec("mujoco") is None:
        pytest.skip("MuJoCo is not installed (the mujoco extra)")
    tried: list[str] = []

    def probe(name: str, timeout: float = 60.0) -> bool:
        tried.append(name)
        return name == "osmesa"

    monkeypatch.setattr(video, "probe_gl_backend", probe)
    monkeypatch.setattr(video.ctypes.util, "find_library", lambda name: f"lib{name}.so")
    video._first_working_backend.cache_clear()
    try:
        assert video.select_gl_backend() == "osmesa" and tried == ["egl", "osmesa"]
        assert os.environ["MUJOCO_GL"] == "osmesa" == os.environ["PYOPENGL_PLATFORM"]
        monkeypatch.delenv("MUJOCO_GL")
        monkeypatch.setattr(video, "probe_gl_backend", lambda name, timeout=60.0: False)
        video._first_working_backend.cache_clear()
        assert video.select_gl_backend() is None
    finally:
        video._first_working_backend.cache_clear()


def test_a_display_or_the_users_choice_is_left_alone(monkeypatch) -> None:
    monkeypatch.setattr(video, "_first_working_backend", lambda: pytest.fail("probed"))
    monkeypatch.setenv("MUJOCO_GL", "glfw")
    assert video.select_gl_backend() == "glfw"
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr(video.sys, "platform", "linux")
    assert video.select_gl_backend() is None


def test_no_backend_is_one_line_naming_what_to_install(headless, monkeypatch) -> None:
    if importlib.util.find_spec("mujoco") is None:
        pytest.skip("MuJoCo is not installed (the mujoco extra)")
    monkeypatch.setenv("MUJOCO_GL", "osmesa")  # a backend whose library may be missing
    if video.probe_gl_backend("osmesa"):
        pytest.skip("OSMesa works here, so rendering with it cannot fail")
    policy = _random_policy(gym.spaces.Box(-1.0, 1.0, (6,), np.float32))
    with pytest.raises(UserError, match="libosmesa6") as info:
        video.record_episodes("HalfCheetah-v5", policy, "clips", max_episode_steps=2,
                              width=32, height=32)
    assert "\n" not in str(info.value)
