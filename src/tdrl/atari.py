"""The Atari pipeline of Mnih et al. (2013, 2015), built on Gymnasium's own wrappers.

    ALE/<Game>-v5 (frameskip=1, repeat_action_probability=0 as in the papers and the zoo's
    NoFrameskip-v4 ids)
    → AtariPreprocessing: up to 30 no-op starts, action repeat 4 with a max over the last two
      frames (flicker), 84×84 grey uint8
    → EpisodicLife (training only): a lost life ends the learner's episode, the game goes on
    → GameScore: records the real, unclipped score of whole games in info
    → reward clipping to sign(r) ∈ {−1, 0, 1} (training only)
    → FrameStackObservation(4): (4, 84, 84), a new episode padded with its reset frame

Evaluation (`training=False`) plays whole games with the real score: no life trick, no clipping.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from tdrl.envs import make_env


def is_atari(env_id: str) -> bool:
    return env_id.startswith("ALE/")


def base_env_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """AtariPreprocessing does the frame skipping, so the ALE env must not (frameskip=1)."""
    return {"frameskip": 1, "repeat_action_probability": 0.0, **env_kwargs}


class EpisodicLife(gym.Wrapper):
    """Loss of a life is terminal for learning (Mnih et al. 2015), without restarting the game.

    Gymnasium's `terminal_on_life_loss` restarts the whole game at every lost life, so the agent
    would never see the later stages of a game; here reset() only resets after a real game over
    and otherwise continues with one no-op step.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.lives = 0
        self.game_over = True

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, rew, terminated, truncated, info = self.env.step(action)
        self.game_over = terminated or truncated
        lives = self.env.unwrapped.ale.lives()
        if 0 < lives < self.lives and not self.game_over:
            terminated = True
            # the next reset() goes on with the same game: loops that reset with a seed of
            # their own after an episode end (to resume exactly) must not restart it here
            info = {**info, "life_lost": True}
        self.lives = lives
        return obs, rew, terminated, truncated, info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if self.game_over or seed is not None:
            obs, info = self.env.reset(seed=seed, options=options)
        else:
            obs, _, terminated, truncated, info = self.env.step(0)
            if terminated or truncated:  # the no-op itself ended the game
                obs, info = self.env.reset(options=options)
        self.lives = self.env.unwrapped.ale.lives()
        self.game_over = False
        return obs, info


def atari_wrappers(training: bool, noop_max: int = 30, frame_skip: int = 4,
                   frame_stack: int = 4, episodic_life: bool = True,
                   clip_rewards: bool = True) -> list[Callable[[gym.Env], gym.Env]]:
    """The wrapper chain above, as callables for `make_vec_env(wrappers=...)`."""
    chain: list[Callable[[gym.Env], gym.Env]] = [
        lambda env: gym.wrappers.AtariPreprocessing(env, noop_max=noop_max, frame_skip=frame_skip,
                                                    screen_size=84, grayscale_obs=True)]
    if training and episodic_life:
        chain.append(EpisodicLife)
    chain.append(GameScore)
    if training and clip_rewards:
        # Atari rewards are integers, so clipping to [−1, 1] is the paper's sign(r)
        chain.append(lambda env: gym.wrappers.TransformReward(env, lambda r: float(np.sign(r))))
    chain.append(lambda env: gym.wrappers.FrameStackObservation(env, frame_stack))
    return chain


class GameScore(gym.Wrapper):
    """`info["game_score"]`: the unclipped score of a whole game, across EpisodicLife's lives."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.score = 0.0
        self.frames = 0

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, rew, terminated, truncated, info = self.env.step(action)
        self.score += float(rew)
        self.frames += 1
        if (terminated or truncated) and self._game_over():
            info = {**info, "game_score": self.score, "game_length": self.frames}
        return obs, rew, terminated, truncated, info

    def _game_over(self) -> bool:
        return not isinstance(self.env, EpisodicLife) or self.env.game_over

    def reset(self, **kwargs: Any):
        if self._game_over() or kwargs.get("seed") is not None:
            self.score, self.frames = 0.0, 0
        return self.env.reset(**kwargs)


def make_atari_env(env_id: str, training: bool = False, render_mode: str | None = None,
                   noop_max: int = 30, frame_skip: int = 4, frame_stack: int = 4,
                   episodic_life: bool = True, clip_rewards: bool = True,
                   **env_kwargs: Any) -> gym.Env:
    """One Atari env with the pipeline; `training=False` gives whole games, real scores."""
    env = make_env(env_id, render_mode=render_mode, **base_env_kwargs(env_kwargs))
    for wrap in atari_wrappers(training, noop_max, frame_skip, frame_stack, episodic_life,
                               clip_rewards):
        env = wrap(env)
    return env
