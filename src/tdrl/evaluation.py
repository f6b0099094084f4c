"""Run a fixed policy for whole episodes and summarise what a user compares: the real return."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from tdrl.errors import UserError

Policy = Callable[[Any], Any]
"""Maps one observation to one action, acting deterministically (greedy / mean action)."""


def episode_seed(seed: int, episode: int, stream: int) -> int:
    """Independent, reproducible reset seeds: stream 0 trains, stream 1 evaluates."""
    return int(np.random.SeedSequence([seed, stream, episode]).generate_state(1)[0])


def evaluate_policy(env: gym.Env, policy: Policy, episodes: int, seed: int = 0,
                    video_dir: Path | None = None) -> dict[str, Any]:
    """Mean/std of undiscounted episode return and length, and each episode's return and length;
    `success_rate` and each episode's success when the final info has ``success``."""
    if video_dir is not None:
        env = _record(env, video_dir)
    try:
        return _run_episodes(env, policy, episodes, seed)
    except Exception as e:
        from tdrl.video import is_gl_failure, no_backend_message

        if video_dir is not None and is_gl_failure(e):  # no OpenGL context for MuJoCo's camera
            raise UserError(no_backend_message()) from e
        raise
    finally:
        env.close()


def _run_episodes(env: gym.Env, policy: Policy, episodes: int, seed: int) -> dict[str, Any]:
    returns, lengths, successes = [], [], []
    for ep in range(episodes):
        obs, info = env.reset(seed=episode_seed(seed, ep, stream=1))
        total, length, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total += float(reward)
            length += 1
            done = terminated or truncated
        returns.append(total)
        lengths.append(length)
        if "success" in info:
            successes.append(bool(info["success"]))
    result: dict[str, Any] = {
        "episodes": episodes,
        "return_mean": float(np.mean(returns)) if returns else float("nan"),
        "return_std": float(np.std(returns)) if returns else float("nan"),
        "length_mean": float(np.mean(lengths)) if lengths else float("nan"),
        "returns": returns,
        "lengths": lengths,
    }
    if successes:
        result["successes"] = successes
        result["success_rate"] = float(np.mean(successes))
        result["success_stderr"] = float(np.std(successes) / np.sqrt(len(successes)))
    return result


def _record(env: gym.Env, video_dir: Path) -> gym.Env:
    """Every episode as an MP4 in `video_dir` (make the env after `tdrl.video.select_gl_backend`
    so that MuJoCo renders without a display)."""
    if env.render_mode != "rgb_array":
        raise UserError("video needs an env made with render_mode='rgb_array'")
    try:
        import moviepy  # noqa: F401  (RecordVideo writes through moviepy)
    except ImportError as e:
        raise UserError("--video needs moviepy; run: pip install 'tdrl[video]'") from e
    with warnings.catch_warnings():
        if not any(Path(video_dir).glob("*.mp4")):  # the folder tdrl just made: nothing to lose
            warnings.filterwarnings("ignore", message=".*Overwriting existing videos")
        return gym.wrappers.RecordVideo(env, str(video_dir), episode_trigger=lambda _: True,
                                        disable_logger=True)
