"""The lecture's grid world: 12 columns × 7 rows, reward 1 in the cell marked R:1.

States are cell indices `row * 12 + col` (row 0 is the top). Actions follow Gymnasium's
toy-text order: 0 left, 1 down, 2 right, 3 up. Moving into the border leaves the agent where
it is. Entering the goal pays 1 and ends the episode; every other transition pays 0. With
`random_start=True` each episode starts in a uniformly drawn non-goal cell (default: the
top-left corner). With `slip > 0` the intended move is replaced, with that probability, by one
of the four moves chosen uniformly (so the intended one can still happen by chance).

The environment exposes its model (`model()`): P(s'|s, a) as successor lists, r[s, a] and the
terminal mask, so dynamic programming can solve it exactly. The model is built on the first
`model()` call, vectorised over all cells, so making a 10⁶-cell grid to step through stays cheap.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from tdrl.envs.model import TabularModel, Transitions

MOVES = ((0, -1), (1, 0), (0, 1), (-1, 0))  # (d_row, d_col) for left, down, right, up
ARROWS = "←↓→↑"


class GridWorld(gym.Env):
    """Deterministic (or slippery) grid world with a single rewarding terminal cell."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["ansi", "rgb_array"], "render_fps": 8}

    def __init__(self, n_rows: int = 7, n_cols: int = 12, goal: tuple[int, int] = (3, 6),
                 start: tuple[int, int] = (0, 0), random_start: bool = False,
                 slip: float = 0.0, render_mode: str | None = None):
        for name, n in (("n_rows", n_rows), ("n_cols", n_cols)):
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
                raise ValueError(f"{name} must be a positive whole number, got {n!r}")
        if n_rows * n_cols < 2:
            raise ValueError("the grid needs at least 2 cells: a goal and a start")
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
        self._model: TabularModel | None = None  # built on the first model() call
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
        n_rows, n_cols = self.shape
        goal = self.index(*self.goal)
        row, col = np.divmod(np.arange(n_rows * n_cols, dtype=np.intp), n_cols)
        # moved[m, s]: the cell that move m leads to from s (border walls: stay in place)
        moved = np.stack([np.clip(row + d_row, 0, n_rows - 1) * n_cols + np.clip(col + d_col, 0, n_cols - 1)
                          for d_row, d_col in MOVES])  # (4, S)
        moved[:, goal] = goal  # absorbing; its value is zero through the terminal mask
        n_actions, n_states = moved.shape
        if self.slip == 0.0:  # one successor per (s, a): where a leads
            P = Transitions(moved.T[None], np.ones((1, n_states, n_actions)), n_states)
        else:
            # successor k of (s, a) is where move k leads: the intended move with probability
            # 1 − slip, plus slip / 4 for each of the four uniformly drawn ones. Neither array
            # depends on both s and a, so both are broadcast views (no (4, S, 4) copies).
            k = np.arange(n_actions)[:, None]
            prob = self.slip / n_actions + (1.0 - self.slip) * (k == np.arange(n_actions)[None, :])
            shape = (n_actions, n_states, n_actions)  # (K, S, A)
            P = Transitions(np.broadcast_to(moved[:, :, None], shape),
                            np.broadcast_to(prob[:, None, :], shape), n_states)
        terminal = np.zeros(n_states, dtype=bool)
        terminal[goal] = True
        r = P @ terminal.astype(float)  # r(s, a) = P(goal|s, a): reward 1 for entering the goal
        r[goal] = 0.0  # the goal's self-loop is not an entry
        return TabularModel.from_terminal_states(P, r, terminal)

    def model(self) -> TabularModel:
        if self._model is None:
            self._model = self._build_model()
        return self._model

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self.random_start:
            # the i-th non-goal cell, i uniform: the draw np_random.choice(non-goal cells) makes,
            # without building the model or a list of 10⁶ cells
            i = int(self.np_random.integers(self.observation_space.n - 1))
            self.state = i + (i >= self.index(*self.goal))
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
