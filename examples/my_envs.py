"""A tiny env module of your own, the way tdrl expects one (see docs/custom_envs.md).

Importing this module registers `Corridor-v0`, so each of these works from the command line
(with this folder on PYTHONPATH):

    tdrl train dqn --env my_envs:Corridor-v0       # the registered id, after `import my_envs`
    tdrl train dqn --env my_envs:Corridor          # the class itself, no registration needed
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np


class Corridor(gym.Env):
    """Walk right along `length` cells to the exit (+1, ends the episode); each step costs 0.01.

    Observation: the one-hot position (Box, float32); actions: 0 = left, 1 = right.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, length: int = 6, render_mode: str | None = None):
        self.length = int(length)
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(0.0, 1.0, (self.length,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.pos = 0

    def _obs(self) -> np.ndarray:
        obs = np.zeros(self.length, np.float32)
        obs[self.pos] = 1.0
        return obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.pos = 0
        return self._obs(), {}

    def step(self, action: int):
        self.pos = int(np.clip(self.pos + (1 if int(action) == 1 else -1), 0, self.length - 1))
        terminated = self.pos == self.length - 1
        return self._obs(), (1.0 if terminated else -0.01), terminated, False, {}

    def render(self) -> np.ndarray:
        """The corridor as a 16-pixel-high strip: the agent red, the exit green."""
        frame = np.full((16, 16 * self.length, 3), 230, np.uint8)
        frame[:, 16 * (self.length - 1):] = (60, 170, 60)
        frame[:, 16 * self.pos:16 * (self.pos + 1)] = (200, 60, 60)
        return frame


if "Corridor-v0" not in gym.registry:
    gym.register("Corridor-v0", entry_point="my_envs:Corridor", max_episode_steps=50)
