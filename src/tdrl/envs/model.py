"""Tabular MDP models: the (P, r, terminal) triple that dynamic programming needs."""

from __future__ import annotations

from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from tdrl.errors import UserError


class TabularModel(NamedTuple):
    P: np.ndarray  # (S, A, S') transition probabilities P(s'|s, a)
    r: np.ndarray  # (S, A) expected reward r(s, a) = Σ_s' P(s'|s,a) R(s, a, s')
    terminal: np.ndarray  # (S,) bool: states only ever entered by an episode's last transition
    P_cont: np.ndarray  # (S, A, S') P(s'|s, a) (1 − d): the mass of transitions that don't end it

    @classmethod
    def from_terminal_states(cls, P: np.ndarray, r: np.ndarray, terminal: np.ndarray) -> TabularModel:
        """A model whose episodes end exactly when a terminal state is entered."""
        return cls(P=P, r=r, terminal=terminal, P_cont=P * ~terminal[None, None, :])


def model_from_toy_text(P: dict[int, dict[int, list[tuple[Any, ...]]]], n_states: int,
                        n_actions: int) -> TabularModel:
    """Convert Gymnasium toy-text's `P[s][a] = [(prob, s', reward, terminated), ...]`."""
    trans = np.zeros((n_states, n_actions, n_states))
    trans_cont = np.zeros_like(trans)
    reward = np.zeros((n_states, n_actions))
    ends = np.zeros(n_states, dtype=bool)
    entered = np.zeros(n_states, dtype=bool)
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
    # termination is per transition (Taxi's drop-off state is also reachable without ending)
    return TabularModel(P=trans, r=reward, terminal=ends & ~entered, P_cont=trans_cont)


def tabular_model(env: gym.Env) -> TabularModel:
    """The model of a tdrl grid world or of a Gymnasium toy-text env (FrozenLake, Taxi, ...)."""
    base = env.unwrapped
    if hasattr(base, "model") and callable(base.model):
        return base.model()
    if hasattr(base, "P") and isinstance(env.observation_space, gym.spaces.Discrete) \
            and isinstance(env.action_space, gym.spaces.Discrete):
        return model_from_toy_text(base.P, int(env.observation_space.n), int(env.action_space.n))
    raise UserError(
        f"env '{env.spec.id if env.spec else base}' exposes no tabular model; Q-iteration needs "
        f"one (tdrl/GridWorld-v0, FrozenLake-v1, CliffWalking, Taxi): use q_learning instead"
    )


def grid_shape(env: gym.Env) -> tuple[int, int] | None:
    """(rows, cols) for grid-shaped tabular envs, so values and policies can be drawn."""
    base = env.unwrapped
    if hasattr(base, "shape") and isinstance(base.shape, tuple) and len(base.shape) == 2:
        return tuple(base.shape)
    if hasattr(base, "nrow") and hasattr(base, "ncol"):
        return int(base.nrow), int(base.ncol)
    return None
