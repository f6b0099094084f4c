"""Tabular MDP models: the (P, r, terminal) triple that dynamic programming needs.

P(s'|s, a) is stored sparse, as successor lists: every (s, a) has the same number K of
successors, the k-th being `next_state[k, s, a]` with probability `prob[k, s, a]` (lists shorter
than K are padded with probability 0). A grid cell has at most a handful of successors, so the
model of a 10⁶-state grid is a few (K, S, A) arrays instead of an (S, A, S) block of 32 TB, and
Σ_s' P(s'|s, a) V(s') is K gathers of V: one vectorised pass per successor, no Python loop over
states and no segment reductions. Duplicated successors are allowed; their probabilities add.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from tdrl.errors import UserError


@dataclass(frozen=True)
class Transitions:
    """P(s'|s, a) as K successor lists; `P @ V` is Σ_s' P(s'|s, a) V(s'), of shape (S, A).

    Arrays indexed by (s, a) are kept action-major in memory (each action's S values
    contiguous, as in a Fortran-ordered (S, A) array): sums and maxima over the few actions are
    then a handful of contiguous passes, where a C-ordered (S, A) array makes NumPy reduce 10⁶
    rows of 4 one by one, ~40× slower.
    """

    next_state: np.ndarray  # (K, S, A) intp: the k-th successor s' of (s, a)
    prob: np.ndarray  # (K, S, A) float64: its probability (0 for padding)
    n_next: int  # S', the number of states a successor index can name

    def __post_init__(self) -> None:
        if self.next_state.shape != self.prob.shape or self.next_state.ndim != 3:
            raise ValueError(f"next_state {self.next_state.shape} and prob {self.prob.shape} must "
                             f"be (K, S, A) arrays of one shape")
        # intp indices: NumPy gathers with int32 ones several times slower (it casts them first)
        object.__setattr__(self, "next_state", _action_major(self.next_state, np.intp))
        object.__setattr__(self, "prob", _action_major(self.prob, np.float64))

    def __matmul__(self, V: np.ndarray) -> np.ndarray:
        nxt, prob = _by_action(self.next_state), _by_action(self.prob)  # (K, A, S) views
        out = prob[0] * _gather(V, nxt[0])  # (A, S)
        for k in range(1, len(prob)):
            out += prob[k] * _gather(V, nxt[k])
        return out.T  # (S, A), action-major like every (s, a) array of the model

    def masked(self, keep: np.ndarray) -> Transitions:
        """P(s'|s, a) · keep(s'): the same successors, with the mass into states not kept removed."""
        nxt, prob = _by_action(self.next_state), _by_action(self.prob)
        kept = np.stack([prob[k] * keep[nxt[k]] for k in range(len(prob))])  # (K, A, S)
        return Transitions(self.next_state, kept.transpose(0, 2, 1), self.n_next)

    def dense(self) -> np.ndarray:
        """The (S, A, S') array, for small models (tests, hand-made MDPs)."""
        K, S, A = self.prob.shape
        P = np.zeros((S, A, self.n_next))
        s, a = np.meshgrid(np.arange(S), np.arange(A), indexing="ij")
        np.add.at(P, (np.broadcast_to(s, (K, S, A)), np.broadcast_to(a, (K, S, A)),
                      self.next_state), self.prob)
        return P

    @classmethod
    def from_dense(cls, P: np.ndarray, like: Transitions | None = None) -> Transitions:
        """Successor lists of a dense (S, A, S') array; with `like`, on its successor lists (for
        P_cont, whose non-zeros are a subset of P's)."""
        if like is not None:
            S, A = P.shape[:2]
            s, a = np.arange(S)[:, None], np.arange(A)[None, :]
            return cls(like.next_state, P[s, a, like.next_state], like.n_next)
        K = max(int((P > 0).sum(axis=2).max(initial=0)), 1)
        # non-zeros first (stable: in increasing s'), then the padding, which gets probability 0
        order = np.argsort(P <= 0, axis=2, kind="stable")[..., :K]  # (S, A, K)
        prob = np.take_along_axis(P, order, axis=2)
        return cls(order.transpose(2, 0, 1), prob.transpose(2, 0, 1), int(P.shape[2]))

    @property
    def nbytes(self) -> int:
        """Bytes held by the arrays (a broadcast view holds only its base's)."""
        return _held_bytes(self.next_state) + _held_bytes(self.prob)


def _by_action(x: np.ndarray) -> np.ndarray:
    return x.transpose(0, 2, 1)  # (K, S, A) → (K, A, S): a C-ordered view for action-major data


def _action_major(x: np.ndarray, dtype: type) -> np.ndarray:
    """x (K, S, A) with each (a) row of S contiguous; broadcast views (stride 0) stay views."""
    x = np.asarray(x)
    view = _by_action(x)
    if x.dtype == dtype and view.strides[-1] in (0, x.itemsize):
        return x
    return _by_action(np.ascontiguousarray(view, dtype=dtype))


def _gather(V: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """V[nxt] for an (A, S) index array; a single (1, S) row where nxt repeats one row for every
    action (a broadcast view, as in a slippery grid whose successors don't depend on a)."""
    if nxt.strides[0] == 0:
        return V[nxt[:1]]
    return V[nxt]


class TabularModel(NamedTuple):
    P: Transitions  # P(s'|s, a), sparse (see the module docstring); `P.dense()` for small models
    r: np.ndarray  # (S, A) expected reward r(s, a) = Σ_s' P(s'|s,a) R(s, a, s')
    terminal: np.ndarray  # (S,) bool: states only ever entered by an episode's last transition
    P_cont: Transitions  # P(s'|s, a) (1 − d): the mass of transitions that don't end it

    @classmethod
    def from_terminal_states(cls, P: Transitions | np.ndarray, r: np.ndarray,
                             terminal: np.ndarray) -> TabularModel:
        """A model whose episodes end exactly when a terminal state is entered (a dense
        (S, A, S') P is converted to successor lists)."""
        if isinstance(P, np.ndarray):
            P = Transitions.from_dense(P)
        return cls(P=P, r=np.asfortranarray(r), terminal=terminal, P_cont=P.masked(~terminal))

    @property
    def nbytes(self) -> int:
        """Bytes of the model's arrays: what one Bellman sweep has to read (P_cont and r)."""
        return _held_bytes(self.P_cont.next_state) + _held_bytes(self.P_cont.prob) \
            + _held_bytes(self.r)


def _held_bytes(x: np.ndarray) -> int:
    while x.base is not None and isinstance(x.base, np.ndarray):
        x = x.base
    return int(x.nbytes)


def model_from_toy_text(P: dict[int, dict[int, list[tuple[Any, ...]]]], n_states: int,
                        n_actions: int) -> TabularModel:
    """Convert Gymnasium toy-text's `P[s][a] = [(prob, s', reward, terminated), ...]`."""
    K = max((len(outcomes) for by_action in P.values() for outcomes in by_action.values()),
            default=1)
    # padding points at s' = 0 with probability 0: harmless in every sum
    next_state = np.zeros((K, n_states, n_actions), dtype=np.intp)
    prob = np.zeros((K, n_states, n_actions))
    prob_cont = np.zeros_like(prob)
    reward = np.zeros((n_states, n_actions))
    ends = np.zeros(n_states, dtype=bool)
    entered = np.zeros(n_states, dtype=bool)
    for s, by_action in P.items():
        for a, outcomes in by_action.items():
            for k, (p, s_next, rew, terminated) in enumerate(outcomes):
                next_state[k, s, a], prob[k, s, a] = s_next, p
                reward[s, a] += p * rew
                if terminated:
                    ends[s_next] |= p > 0
                else:
                    prob_cont[k, s, a] = p
                    entered[s_next] |= p > 0
    # termination is per transition (Taxi's drop-off state is also reachable without ending)
    return TabularModel(P=Transitions(next_state, prob, n_states), r=np.asfortranarray(reward),
                        terminal=ends & ~entered,
                        P_cont=Transitions(next_state, prob_cont, n_states))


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
