"""The sparse tabular model (successor lists) against the dense (S, A, S') construction it
replaced, and dynamic programming on grids far too large for a dense model."""

from __future__ import annotations

import time
import tracemalloc
from pathlib import Path

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np
import pytest
from gymnasium.utils import seeding
from matplotlib.quiver import Quiver

import tdrl
from tdrl.algos.tabular import bellman_backup, greedy_policy, q_iteration
from tdrl.cli import main
from tdrl.envs.gridworld import GridWorld
from tdrl.envs.model import TabularModel, Transitions, tabular_model
from tdrl.plotting import goal_cells

GAMMA = 0.9

# ---- the dense references: the construction the sparse model replaced ----------------------


def dense_grid_model(env: GridWorld) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """P[s, a, s'], r[s, a] and the terminal mask, cell by cell in Python loops."""
    n_states, n_actions = env.observation_space.n, env.action_space.n
    goal = env.index(*env.goal)
    P = np.zeros((n_states, n_actions, n_states))
    for s in range(n_states):
        if s == goal:
            P[s, :, s] = 1.0
            continue
        for a in range(n_actions):
            P[s, a, env._next_state(s, a)] += 1.0 - env.slip
            for slipped in range(n_actions):
                P[s, a, env._next_state(s, slipped)] += env.slip / n_actions
    terminal = np.zeros(n_states, dtype=bool)
    terminal[goal] = True
    return P, P[:, :, goal] * ~terminal[:, None], terminal


def dense_toy_text(P: dict, n_states: int, n_actions: int):
    trans = np.zeros((n_states, n_actions, n_states))
    trans_cont = np.zeros_like(trans)
    reward = np.zeros((n_states, n_actions))
    ends, entered = np.zeros(n_states, dtype=bool), np.zeros(n_states, dtype=bool)
    for s, by_action in P.items():
        for a, outcomes in by_action.items():
            for prob, s_next, rew, terminated in outcomes:
                trans[s, a, s_next] += prob
                reward[s, a] += prob * rew
                if terminated:
                    ends[s_next] |= prob > 0
                else:
                    trans_cont[s, a, s_next] += prob
                    entered[s_next] |= prob > 0
    return trans, reward, ends & ~entered, trans_cont


def dense_goal_cells(P: np.ndarray, r: np.ndarray, terminal: np.ndarray) -> np.ndarray:
    enters = (P > 0) & ~terminal[:, None, None]
    reached = enters.any(axis=(0, 1))
    return terminal & reached & ~(enters & ~(r[:, :, None] > 0)).any(axis=(0, 1))


def dense_q_iteration(P_cont: np.ndarray, r: np.ndarray, gamma: float, sweeps: int) -> np.ndarray:
    Q = np.zeros_like(r)
    for _ in range(sweeps):
        Q = r + gamma * P_cont @ Q.max(axis=1)
    return Q


# ---- the sparse model equals the dense one -------------------------------------------------

GRIDS = [
    {},  # the lecture's 12 × 7
    {"n_rows": 4, "n_cols": 5, "goal": (0, 4), "slip": 0.2},
    {"n_rows": 3, "n_cols": 3, "goal": (1, 1), "slip": 1.0, "random_start": True},
    {"n_rows": 1, "n_cols": 6, "goal": (0, 0), "start": (0, 5)},
    {"n_rows": 5, "n_cols": 2, "goal": (4, 1), "slip": 0.05, "random_start": True},
]


@pytest.mark.parametrize("kwargs", GRIDS)
def test_grid_model_equals_the_dense_construction(kwargs):
    env = GridWorld(**kwargs)
    P, r, terminal = dense_grid_model(env)
    model = env.model()
    assert np.allclose(model.P.dense(), P, atol=1e-15)
    assert np.allclose(model.r, r, atol=1e-15)
    assert np.array_equal(model.terminal, terminal)
    assert np.allclose(model.P_cont.dense(), P * ~terminal[None, None, :], atol=1e-15)
    Q, _ = q_iteration(model, GAMMA, tol=1e-12)
    Q_dense = dense_q_iteration(P * ~terminal[None, None, :], r, GAMMA, 400)
    assert np.allclose(Q, Q_dense, atol=1e-10)


@pytest.mark.parametrize("env_id, kwargs", [
    ("FrozenLake-v1", {"is_slippery": True}),
    ("FrozenLake-v1", {"is_slippery": False}),
    ("FrozenLake8x8-v1", {}),
    ("CliffWalking-v1", {}),
    ("Taxi-v4" if "Taxi-v4" in gym.registry else "Taxi-v3", {}),
])
def test_toy_text_model_equals_the_dense_conversion(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    n_states, n_actions = env.observation_space.n, env.action_space.n
    P, r, terminal, P_cont = dense_toy_text(env.unwrapped.P, n_states, n_actions)
    model = tabular_model(env)
    assert np.allclose(model.P.dense(), P, atol=1e-15)
    assert np.allclose(model.P_cont.dense(), P_cont, atol=1e-15)
    assert np.allclose(model.r, r) and np.array_equal(model.terminal, terminal)
    assert np.array_equal(goal_cells(model.P, model.r, model.terminal),
                          dense_goal_cells(P, r, terminal))
    Q = np.random.default_rng(0).normal(size=(n_states, n_actions))
    assert np.allclose(bellman_backup(Q, model, 0.99), r + 0.99 * P_cont @ Q.max(axis=1))


def test_taxi_termination_is_per_transition_not_per_state():
    """Taxi's drop-off square is also entered without ending, so P_cont ≠ P · (1 − terminal)."""
    env = gym.make("Taxi-v4" if "Taxi-v4" in gym.registry else "Taxi-v3")
    model = tabular_model(env)
    masked = model.P.masked(~model.terminal).dense()
    assert not np.allclose(masked, model.P_cont.dense())


def test_dense_round_trip_and_backup_on_a_random_sparse_mdp():
    """Rows with 1 to 5 successors (so the lists are padded), checked against P @ V densely."""
    rng = np.random.default_rng(1)
    S, A = 30, 3
    P = np.zeros((S, A, S))
    for s in range(S):
        for a in range(A):
            succ = rng.choice(S, size=rng.integers(1, 6), replace=False)
            P[s, a, succ] = rng.dirichlet(np.ones(len(succ)))
    terminal = np.zeros(S, dtype=bool)
    terminal[[4, 17]] = True
    r = rng.normal(size=(S, A))
    model = TabularModel.from_terminal_states(P, r, terminal)
    assert model.P.prob.shape[0] == 5  # the longest successor list
    assert np.array_equal(model.P.dense(), P)
    Q = rng.normal(size=(S, A))
    expected = r + 0.7 * (P * ~terminal[None, None, :]) @ Q.max(axis=1)
    assert np.allclose(bellman_backup(Q, model, 0.7), expected, atol=1e-14)
    like = Transitions.from_dense(P * ~terminal[None, None, :], like=model.P)
    assert np.array_equal(like.dense(), model.P_cont.dense())


def test_slippery_grid_model_is_broadcast_views_not_copies():
    """Successors and probabilities of a slippery grid depend on (k, s) and (k, a) only: the
    model of a 200 × 200 grid stays near the bytes of P_cont itself."""
    model = GridWorld(n_rows=200, n_cols=200, slip=0.1).model()
    n_entries = 4 * 200 * 200 * 4  # K × S × A
    assert model.P.nbytes < 8 * 4 * 200 * 200 + 1000  # the (4, S) moves, not (4, S, 4)
    assert model.nbytes <= 8 * n_entries + 8 * 4 * 200 * 200 + 8 * 200 * 200 * 4


# ---- large grids ---------------------------------------------------------------------------


def test_creating_a_million_cell_grid_builds_no_model():
    tracemalloc.start()
    start = time.perf_counter()
    env = gym.make("tdrl/GridWorld-v0", n_rows=1000, n_cols=1000, random_start=True)
    obs, _ = env.reset(seed=0)
    obs, reward, *_ = env.step(2)
    elapsed = time.perf_counter() - start
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert 0 <= obs < 10**6 and reward == 0.0
    assert peak < 2**20, peak  # under 1 MiB: no (S, ...) array was made
    assert elapsed < 1.0


def test_random_start_draws_the_cells_the_model_based_draw_did():
    env = GridWorld(n_rows=4, n_cols=5, goal=(2, 3), random_start=True)
    candidates = np.flatnonzero(~env.model().terminal)
    rng, _ = seeding.np_random(7)  # the generator reset(seed=7) makes
    expected = [int(rng.choice(candidates)) for _ in range(50)]
    drawn = [env.reset(seed=7)[0]] + [env.reset()[0] for _ in range(49)]
    assert drawn == expected


def test_300_by_300_grid_solves_in_seconds_with_the_lecture_values():
    env = GridWorld(n_rows=300, n_cols=300, goal=(150, 120))
    start = time.perf_counter()
    model = env.model()
    Q, residuals = q_iteration(model, GAMMA)
    elapsed = time.perf_counter() - start
    assert residuals[-1] < 1e-10
    assert elapsed < 20.0, elapsed  # ~1 s on one core; the dense model would need 2.6 TB
    assert model.nbytes < 40 * Q.size  # a few arrays of S × A numbers, no S × S block
    rng = np.random.default_rng(0)
    for row, col in rng.integers(0, 300, size=(40, 2)):
        d = abs(row - 150) + abs(col - 120)
        if d == 0:
            continue
        s = env.index(row, col)
        # the best move is worth γ^(d−1) (far cells: below tol, where Q-iteration stopped)
        assert Q[s].max() == pytest.approx(GAMMA ** (d - 1), abs=1e-9)
    policy = greedy_policy(Q)
    assert policy[env.index(140, 100)] in (1, 2)  # down or right towards the goal
    assert policy[env.index(160, 150)] in (0, 3)  # left or up


def test_large_grid_picture_is_a_heat_map_with_arrows_on_a_sub_grid(monkeypatch, capsys):
    figures = []
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figure to inspect it
    result = tdrl.train("q_iteration", env_kwargs={"n_rows": 70, "n_cols": 90, "goal": [3, 6]},
                        progress=False, verbose=False)
    out = capsys.readouterr().out
    assert "70 × 90 grid, too large for the value table" in out
    assert result.summary["converged"] and result.summary["eval_length_mean"] == 9.0
    assert Path(result.summary["picture"]).stat().st_size > 10_000
    ax = figures[-1].axes[0]
    quivers = [c for c in ax.collections if isinstance(c, Quiver)]
    assert len(quivers) == 1 and not ax.texts  # one quiver call, no per-cell numbers
    q = quivers[0]
    assert len(q.U) <= 32 * 32
    # every arrow points the greedy way (screen y points up, the image's rows down)
    Q = np.load(result.run_dir / "q_table.npy")
    policy = greedy_policy(Q)
    cols, rows = q.X.astype(int), q.Y.astype(int)
    screen = {0: (-1, 0), 1: (0, -1), 2: (1, 0), 3: (0, 1)}
    for c, r, u, w in zip(cols, rows, q.U, q.V, strict=True):
        assert screen[int(policy[r * 90 + c])] == (u, w)
    assert "arrows every 3 cells" in ax.get_title().replace("\n", " ")


def test_small_grid_keeps_the_full_picture_and_table(capsys):
    result = tdrl.train("q_iteration", env_kwargs={"n_rows": 4, "n_cols": 5, "goal": [3, 4]},
                        progress=False, verbose=False)
    out = capsys.readouterr().out
    assert "V*(s) and greedy policy a*(s)" in out and "too large" not in out
    table = [line for line in out.splitlines() if "●" in line]
    assert len(table) == 1 and table[0].split()[4] == "goal"  # row 3's last cell
    assert result.summary["eval_length_mean"] == 7.0  # (0, 0) → (3, 4)


@pytest.mark.parametrize("kwargs, fragment", [
    ("n_rows=0", "n_rows must be a positive whole number"),
    ("n_cols=-3", "n_cols must be a positive whole number"),
    ("n_rows=1,n_cols=1,goal=[0,0]", "at least 2 cells"),
    ("n_rows=2.5", "n_rows must be a positive whole number"),
])
def test_bad_grid_size_is_one_line_and_exit_2(capsys, kwargs, fragment):
    code = main(["train", "q_iteration", "--env-kwargs", kwargs, "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err and fragment in lines[0], err


def test_wrong_successor_lists_fail_the_dense_comparison():
    """The equality test above can fail: a model whose successor lists point one cell off."""
    env = GridWorld(n_rows=4, n_cols=5, goal=(0, 4), slip=0.2)
    P, _, _ = dense_grid_model(env)
    model = env.model()
    shifted = Transitions((model.P.next_state + 1) % model.P.n_next, model.P.prob, model.P.n_next)
    assert not np.allclose(shifted.dense(), P)


def test_cells_beyond_the_tolerance_are_reported_and_get_no_arrow(monkeypatch, capsys):
    """γ = 0.5: V* = 0.5^(d−1) < tol = 1e-10 beyond d ≈ 34, so Q-iteration stops before values
    reach the far corner; there every action is worth 0 and no arrow is drawn."""
    figures = []
    monkeypatch.setattr(plt, "close", figures.append)
    result = tdrl.train("q_iteration", env_kwargs={"n_rows": 60, "n_cols": 60, "goal": [0, 0],
                                                   "start": [1, 1]},
                        gamma=0.5, progress=False, verbose=False, eval_episodes=0)
    out = capsys.readouterr().out
    Q = np.load(result.run_dir / "q_table.npy")
    tied = Q.min(axis=1) == Q.max(axis=1)
    tied[0] = False  # the goal is terminal
    distance = np.add.outer(np.arange(60), np.arange(60)).ravel()
    assert tied[distance > 40].all() and not tied[(distance > 0) & (distance < 30)].any()
    assert result.summary["tied_states"] == tied.sum()
    assert f"note: in {tied.sum():,} of 3,600 states all actions have the same Q" in out
    ax = figures[-1].axes[0]
    (q,) = [c for c in ax.collections if isinstance(c, Quiver)]
    drawn = q.Y.astype(int) * 60 + q.X.astype(int)
    assert len(drawn) > 0 and not tied[drawn].any()
    assert "none where all actions tie" in ax.get_title().replace("\n", " ")
    assert "log scale" in figures[-1].axes[1].get_ylabel()  # 1 down to 1e-10: decades
