"""The lecture's grid world: 12 columns × 7 rows, reward 1 in the cell marked R:1.

States are cell indices `row * 12 + col` (row 0 is the top). Actions follow Gymnasium's
toy-text order: 0 left, 1 down, 2 right, 3 up. Moving into the border leaves the agent where
it is. Entering the goal pays 1 and ends the episode; every other transition pays 0. With
`random_start=True` each episode starts in a uniformly drawn non-goal cell (default: the
top-left corner). With `slip > 0` the intended move is replaced, with that probability, by one
of the four moves chosen uniformly (so the intended one can still happen by chance).

The environment exposes its model (`model()`): P[s, a, s'], r[s, a] and the terminal mask, so
dynamic programming can solve it exactly.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from tdrl.envs.model import TabularModel

MOVES = ((0, -1), (1, 0), (0, 1), (-1, 0))  # (d_row, d_col) for left, down, right, up
ARROWS = "←↓→↑"


class GridWorld(gym.Env):
    """Deterministic (or slippery) grid world with a single rewarding terminal cell."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["ansi", "rgb_array"], "render_fps": 8}

    def __init__(self, n_rows: int = 7, n_cols: int = 12, goal: tuple[int, int] = (3, 6),
                 start: tuple[int, int] = (0, 0), random_start: bool = False,
                 slip: float = 0.0, render_mode: str | None = None):
        if not 0.0 <= slip <= 1.0:
            raise ValueError(f"slip must be in [0, 1], got {slip}")
        if not (0 <= goal[0] < n_rows and 0 <= goal[1] < n_cols):
            raise ValueError(f"goal {goal} is outside the {n_rows}x{n_cols} grid")
        if tuple(start) == tuple(goal) or not (0 <= start[0] < n_rows and 0 <= start[1] < n_cols):
            raise ValueError(f"start {start} must be a non-goal cell inside the grid")
        self.shape = (n_rows, n_cols)
        self.goal = tuple(goal)
        self.start = tuple(start)
        self.random_start = bool(random_start)
        self.slip = float(slip)
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Discrete(n_rows * n_cols)
        self.action_space = gym.spaces.Discrete(4)
        self._model = self._build_model()
        self.state = 0

    def index(self, row: int, col: int) -> int:
        return row * self.shape[1] + col

    def cell(self, state: int) -> tuple[int, int]:
        return divmod(int(state), self.shape[1])

    def _next_state(self, state: int, action: int) -> int:
        row, col = self.cell(state)
        d_row, d_col = MOVES[action]
        row = min(max(row + d_row, 0), self.shape[0] - 1)  # border walls: stay in place
        col = min(max(col + d_col, 0), self.shape[1] - 1)
        return self.index(row, col)

    def _build_model(self) -> TabularModel:
        n_states, n_actions = self.observation_space.n, self.action_space.n
        goal = self.index(*self.goal)
        P = np.zeros((n_states, n_actions, n_states))
        for s in range(n_states):
            if s == goal:
                P[s, :, s] = 1.0  # absorbing; its value is zero through the terminal mask
                continue
            for a in range(n_actions):
                P[s, a, self._next_state(s, a)] += 1.0 - self.slip
                for slipped in range(n_actions):
                    P[s, a, self._next_state(s, slipped)] += self.slip / n_actions
        terminal = np.zeros(n_states, dtype=bool)
        terminal[goal] = True
        r = P[:, :, goal] * ~terminal[:, None]  # reward 1 for entering the goal
        return TabularModel.from_terminal_states(P, r, terminal)

    def model(self) -> TabularModel:
        return self._model

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self.random_start:
            candidates = np.flatnonzero(~self._model.terminal)
            self.state = int(self.np_random.choice(candidates))
        else:
            self.state = self.index(*self.start)
        return self.state, {}

    def step(self, action: int):
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r}; the grid world takes 0..3")
        if self.slip > 0 and self.np_random.random() < self.slip:
            action = int(self.np_random.integers(4))
        self.state = self._next_state(self.state, int(action))
        terminated = self.state == self.index(*self.goal)
        return self.state, float(terminated), terminated, False, {}

    def render(self):
        if self.render_mode == "ansi":
            rows = []
            for r in range(self.shape[0]):
                line = ""
                for c in range(self.shape[1]):
                    s = self.index(r, c)
                    line += "A" if s == self.state else ("G" if (r, c) == self.goal else ".")
                rows.append(line)
            return "\n".join(rows) + "\n"
        if self.render_mode == "rgb_array":
            cell = 16
            img = np.full((self.shape[0] * cell, self.shape[1] * cell, 3), 235, dtype=np.uint8)
            img[::cell, :] = 180
            img[:, ::cell] = 180
            for (r, c), color in ((self.goal, (60, 170, 60)), (self.cell(self.state), (200, 60, 60))):
                img[r * cell + 2:(r + 1) * cell - 1, c * cell + 2:(c + 1) * cell - 1] = color
            return img
        return None
