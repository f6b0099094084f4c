"""The tabular value picture: goal and holes told apart, axis labels, a title that fits."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np
import pytest

from tdrl.envs.gridworld import GridWorld
from tdrl.envs.model import model_from_toy_text
from tdrl.plotting import goal_cells, grid_table, plot_values_and_policy


def _frozen_lake(slippery: bool):
    env = gym.make("FrozenLake-v1", is_slippery=slippery).unwrapped
    return model_from_toy_text(env.P, env.observation_space.n, env.action_space.n)


@pytest.mark.parametrize("slippery", [False, True])
def test_frozen_lake_goal_is_the_goal_and_holes_are_not(slippery: bool) -> None:
    model = _frozen_lake(slippery)
    goal = goal_cells(model.P, model.r, model.terminal)
    assert np.flatnonzero(goal).tolist() == [15]  # the bottom-right "G" of the 4x4 map
    holes = np.flatnonzero(model.terminal & ~goal).tolist()
    assert holes == [5, 7, 11, 12]  # the map's "H" cells


def test_grid_world_goal() -> None:
    model = GridWorld().model()
    goal = goal_cells(model.P, model.r, model.terminal)
    assert np.flatnonzero(goal).tolist() == [3 * 12 + 6]


def test_picture_and_table_label_goal_and_end(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    model = _frozen_lake(True)
    goal = goal_cells(model.P, model.r, model.terminal)
    values, policy = np.linspace(0, 1, 16), np.zeros(16, int)
    table = grid_table(values, policy, (4, 4), model.terminal, goal)
    assert table.splitlines()[3].split()[3] == "goal" and table.count("end") == 4

    figures = []
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figure to inspect it
    title = "Q-iteration: V* and greedy policy, FrozenLake-v1, γ=0.99"
    plot_values_and_policy(values, policy, (4, 4), model.terminal, tmp_path / "v.png", title, goal)
    fig = figures[0]
    ax = fig.axes[0]
    assert ax.get_xlabel() == "column" and ax.get_ylabel() == "row"
    texts = [t.get_text() for t in ax.texts]
    assert texts.count("goal") == 1 and texts.count("end") == 4
    fig.canvas.draw()
    title_box = ax.title.get_window_extent()
    fig_box = fig.bbox
    assert title_box.x0 >= fig_box.x0 and title_box.x1 <= fig_box.x1  # not clipped at the edges
    assert ax.title.get_text().replace("\n", " ") == title
