"""Q-iteration and Q-learning against hand-computed values and independent references."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest

import tdrl
from tdrl.algos.tabular import (
    bellman_backup,
    greedy_policy,
    q_iteration,
    q_learning_target,
)
from tdrl.envs.gridworld import MOVES, GridWorld
from tdrl.envs.model import tabular_model

GAMMA = 0.9
LEFT, DOWN, RIGHT, UP = range(4)


def manhattan(cell, goal=(3, 6)):
    return abs(cell[0] - goal[0]) + abs(cell[1] - goal[1])


@pytest.fixture(scope="module")
def grid_solution():
    env = GridWorld()
    Q, residuals = q_iteration(env.model(), GAMMA)
    return env, Q, residuals


@pytest.mark.parametrize("cell", [(0, 0), (3, 5), (6, 11), (2, 6), (0, 6), (5, 2)])
def test_grid_q_star_is_gamma_to_the_distance(grid_solution, cell):
    """d moves from the goal: a shortest-path move is worth γ^(d−1), a wall bump γ^d, away γ^(d+1)."""
    env, Q, _ = grid_solution
    s = env.index(*cell)
    d = manhattan(cell)
    for a, (dr, dc) in enumerate(MOVES):
        r, c = cell[0] + dr, cell[1] + dc
        if not (0 <= r < 7 and 0 <= c < 12):
            expected = GAMMA**d  # bumped into the border: still d moves away, one step later
        elif manhattan((r, c)) < d:
            expected = GAMMA ** (d - 1)
        else:
            expected = GAMMA ** (d + 1)
        assert Q[s, a] == pytest.approx(expected, abs=1e-9), (cell, a)


def test_grid_layout_matches_the_lecture():
    env = GridWorld()
    assert env.observation_space.n == 12 * 7
    model = env.model()
    goal = env.index(3, 6)
    assert model.terminal[goal] and model.terminal.sum() == 1
    # entering R:1 from the left pays 1; nothing else pays
    assert model.r[env.index(3, 5), RIGHT] == 1.0
    assert model.r.sum() == 4.0
    assert np.allclose(model.P.dense().sum(axis=2), 1.0)


def test_residual_contracts_by_gamma(grid_solution):
    _, _, residuals = grid_solution
    assert residuals[-1] < 1e-10
    for prev, nxt in itertools.pairwise(residuals):
        assert nxt <= GAMMA * prev + 1e-12


def test_backup_is_the_lecture_formula_on_a_two_state_mdp():
    """Q_{k+1}(s,a) = r(s,a) + γ Σ P(s'|s,a) max_a' Q_k(s',a'), computed by hand."""
    from tdrl.envs.model import TabularModel

    P = np.zeros((2, 2, 2))
    P[0, 0] = [0.5, 0.5]
    P[0, 1] = [0.0, 1.0]
    P[1, :, 1] = 1.0
    model = TabularModel.from_terminal_states(P, np.array([[1.0, 0.0], [2.0, 3.0]]),
                                              np.array([False, False]))
    Q = np.array([[1.0, 4.0], [2.0, 6.0]])
    out = bellman_backup(Q, model, 0.5)
    assert out[0, 0] == pytest.approx(1.0 + 0.5 * (0.5 * 4.0 + 0.5 * 6.0))
    assert out[0, 1] == pytest.approx(0.0 + 0.5 * 6.0)
    assert out[1, 1] == pytest.approx(3.0 + 0.5 * 6.0)


def test_frozenlake_slippery_value_matches_linear_solve():
    """V* of the DP policy equals the exact solution of V = r_π + γ P_π V (terminal V = 0)."""
    env = gym.make("FrozenLake-v1", is_slippery=True)
    model = tabular_model(env)
    gamma = 0.99
    Q, _ = q_iteration(model, gamma, tol=1e-12)
    pi = greedy_policy(Q)
    states = np.arange(len(pi))
    P_pi = model.P.dense()[states, pi] * ~model.terminal[None, :]  # nothing is earned after the end
    r_pi = model.r[states, pi]
    V_ref = np.linalg.solve(np.eye(len(pi)) - gamma * P_pi, r_pi)
    V_ref[model.terminal] = 0.0
    assert np.allclose(Q.max(axis=1) * ~model.terminal, V_ref, atol=1e-8)
    assert V_ref[0] == pytest.approx(0.5420, abs=1e-3)  # the known optimum at γ = 0.99


def test_cliffwalking_optimum_is_thirteen_steps():
    env = gym.make("CliffWalking-v1")
    Q, _ = q_iteration(tabular_model(env), gamma=1.0, tol=1e-12, max_sweeps=1000)
    assert Q[36].max() == pytest.approx(-13.0)  # start cell: up, 11 × right, down


def test_taxi_model_is_solvable():
    env = gym.make("Taxi-v4" if "Taxi-v4" in gym.registry else "Taxi-v3")
    model = tabular_model(env)
    Q, residuals = q_iteration(model, gamma=0.99, tol=1e-9)
    assert residuals[-1] < 1e-9
    assert (model.P.dense() - model.P_cont.dense()).max() == 1.0  # the drop-off transition ends the episode
    result = tdrl.evaluation.evaluate_policy(env, lambda s: int(Q[s].argmax()), episodes=5)
    assert result["return_mean"] > 0  # every episode delivers the passenger (+20, −1 per move)
    # per episode: −1 for each of the length − 1 moves, +20 for the drop-off
    assert result["returns"] == [21.0 - n for n in result["lengths"]]
    assert "successes" not in result  # Taxi's info has no success flag

    class Delivered(gym.Wrapper):
        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            return obs, reward, terminated, truncated, {**info, "success": reward > 0}

    flagged = tdrl.evaluation.evaluate_policy(Delivered(env), lambda s: int(Q[s].argmax()), 5)
    assert flagged["successes"] == [True] * 5 and flagged["success_rate"] == 1.0


def test_q_learning_target_terminated_vs_truncated():
    next_q = np.array([0.2, 0.7, -1.0])
    assert q_learning_target(1.0, next_q, terminated=True, gamma=0.9) == 1.0
    # truncation is not termination: the target still bootstraps
    assert q_learning_target(1.0, next_q, terminated=False, gamma=0.9) == pytest.approx(1.63)


def test_q_learning_greedy_policy_equals_dp(grid_solution):
    env, Q_star, _ = grid_solution
    result = tdrl.train("q_learning", env="tdrl/GridWorld-v0", total_steps=40_000, seed=3,
                        env_kwargs={"random_start": True}, lr=1.0, progress=False, verbose=False,
                        eval_episodes=0)
    Q = np.load(result.run_dir / "q_table.npy")
    assert result.summary["q_error_vs_dp"] < 1e-6
    optimal = np.isclose(Q_star, Q_star.max(axis=1, keepdims=True))
    learned = greedy_policy(Q)
    for s in np.flatnonzero(~env.model().terminal):
        assert optimal[s, learned[s]], s


def test_q_learning_with_a_wrong_sign_fails_the_convergence_check(monkeypatch):
    """The convergence test above can fail: the same training run with y's sign flipped
    ends far from Q*."""
    import tdrl.algos.tabular as tabular

    right = tabular.q_learning_target
    monkeypatch.setattr(tabular, "q_learning_target", lambda *args: -right(*args))
    result = tdrl.train("q_learning", env="tdrl/GridWorld-v0", total_steps=40_000, seed=3,
                        env_kwargs={"random_start": True}, lr=1.0, progress=False, verbose=False,
                        eval_episodes=0)
    assert result.summary["q_error_vs_dp"] > 0.1


def test_q_iteration_train_writes_pictures_and_solves_grid():
    result = tdrl.train("q_iteration", progress=False, verbose=False)
    assert result.summary["converged"]
    assert result.summary["eval_return_mean"] == 1.0
    assert result.summary["eval_length_mean"] == 9.0  # (0,0) → (3,6): 3 down + 6 right
    assert (result.run_dir / "values_policy.png").stat().st_size > 10_000
    assert (result.run_dir / "config.yaml").is_file()


def test_slippery_grid_rows_are_distributions():
    env = GridWorld(slip=0.3)
    assert np.allclose(env.model().P.dense().sum(axis=2), 1.0)
    Q, _ = q_iteration(env.model(), GAMMA)
    assert Q[env.index(0, 0)].max() < GAMMA**8  # slipping can only cost value


def test_gridworld_passes_gymnasium_env_checker_and_is_registered():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("tdrl/GridWorld-v0", random_start=True, slip=0.1)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    again, _ = env.reset(seed=0)
    assert obs == again  # seeded random starts repeat
    assert env.spec.max_episode_steps == 200
