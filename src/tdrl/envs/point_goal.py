"""A point steered to a goal on the plane, with Dict observations (`tdrl/PointGoal-v0`).

The observation is a dict in Gymnasium-Robotics' goal convention: ``observation`` (the point's
position), ``desired_goal`` (the goal, drawn anew each episode) and ``achieved_goal`` (where the
point is). With ``image=True`` a fourth key, ``image``, is a 36×36 RGB top-down picture (uint8,
channels last, as a camera gives it): the point red, the goal green.

Dynamics: p ← clip(p + 0.1 a, −1, 1) with a ∈ [−1, 1]² (``discrete=True``: 5 actions, stay and
±0.1 along x or y). Reward −‖p − g‖ every step; the episode terminates once ‖p − g‖ < 0.1
(``info["success"]``) and is truncated after 50 steps. Over 200 episodes a random policy scores
−53, heading for the centre (blind to the goal) −39, going straight to the goal −5.5.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

STEP = 0.1
RADIUS = 0.1
SIZE = 36
MOVES = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], np.float32)


class PointGoal(gym.Env):
    """A point on [−1, 1]² reaching a random goal; Dict observations."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, discrete: bool = False, image: bool = False,
                 render_mode: str | None = None):
        self.discrete, self.image, self.render_mode = bool(discrete), bool(image), render_mode
        plane = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        spaces: dict[str, gym.Space[Any]] = {"observation": plane, "desired_goal": plane,
                                             "achieved_goal": plane}
        if self.image:
            spaces["image"] = gym.spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8)
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space: gym.Space[Any] = (gym.spaces.Discrete(len(MOVES)) if self.discrete
                                             else gym.spaces.Box(-1.0, 1.0, (2,), np.float32))
        self.point = np.zeros(2, np.float32)
        self.goal = np.zeros(2, np.float32)

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        self.point = self.np_random.uniform(-1.0, 1.0, 2).astype(np.float32)
        self.goal = self.np_random.uniform(-1.0, 1.0, 2).astype(np.float32)
        return self._obs(), {}

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        move = MOVES[int(action)] if self.discrete else np.clip(
            np.asarray(action, np.float32).reshape(2), -1.0, 1.0)
        self.point = np.clip(self.point + STEP * move, -1.0, 1.0).astype(np.float32)
        distance = float(np.linalg.norm(self.point - self.goal))
        success = distance < RADIUS
        return self._obs(), -distance, success, False, {"success": success}

    def _obs(self) -> dict[str, np.ndarray]:
        obs = {"observation": self.point.copy(), "desired_goal": self.goal.copy(),
               "achieved_goal": self.point.copy()}
        if self.image:
            obs["image"] = self.picture()
        return obs

    def picture(self) -> np.ndarray:
        """(36, 36, 3) uint8: black plane, goal green, point red (3×3 pixels each)."""
        img = np.zeros((SIZE, SIZE, 3), np.uint8)
        for where, channel in ((self.goal, 1), (self.point, 0)):
            col, row = ((where + 1.0) / 2.0 * (SIZE - 3)).round().astype(int)
            img[SIZE - 3 - row:SIZE - row, col:col + 3, channel] = 255
        return img

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array":
            return np.kron(self.picture(), np.ones((8, 8, 1), np.uint8))  # 288×288 for videos
        return None
