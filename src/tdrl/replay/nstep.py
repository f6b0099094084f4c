"""n-step returns over a ring of transitions from N envs (Sutton & Barto §7.1).

n-step returns are computed when sampling, from the stored 1-step data:
    R = Σ_{k<m} γ^k r_{t+k},  s' = s_{t+m},  discount = γ^m,  m = min(n, steps to episode end),
so changing n never changes what is stored. Slots whose n-step window is not complete yet are not
sampleable; samplers draw again for those (rejection keeps the distribution exact over the
sampleable slots).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np
import torch

from tdrl.replay.uniform import Batch, ReplayBuffer


class Sample(NamedTuple):
    batch: Batch  # rew is the n-step return R, next_obs is s_{t+m}, terminated at s_{t+m}
    discount: torch.Tensor  # (B,) γ^m, the factor in front of the bootstrap
    weights: torch.Tensor | None  # (B,) importance weights; None for uniform replay (all 1)
    idx: torch.Tensor  # (B,) slot indices, for priority updates


class SlotMemory(Protocol):
    """What the samplers need from a memory."""

    num_slots: int

    def filled(self) -> int: ...
    def sampleable(self, idx: torch.Tensor) -> torch.Tensor: ...
    def gather(self, idx: torch.Tensor, gamma: float,
               n_step: int) -> tuple[Batch, torch.Tensor]: ...


def n_step_indices(idx: torch.Tensor, rew: torch.Tensor, ends: torch.Tensor, stride: int,
                   num_slots: int, n_step: int, gamma: float
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(R, last slot, m): sum γ^k r over the window, stopping after a slot whose episode ended.

    `stride` is the distance between consecutive steps of the same env in the ring.
    """
    ret = torch.zeros(idx.shape, dtype=torch.float32)
    last = idx.clone()
    steps = torch.zeros(idx.shape, dtype=torch.float32)
    alive = torch.ones(idx.shape, dtype=torch.float32)
    for k in range(n_step):
        q = (idx + k * stride) % num_slots
        ret += alive * gamma**k * rew[q]
        steps += alive
        last = torch.where(alive.bool(), q, last)
        alive = alive * (1.0 - ends[q])  # the window stops where the episode ended
    return ret, last, steps


# ---- vector observations -------------------------------------------------------------------


class VectorReplay:
    """Ring of transitions from `num_envs` envs; env i's step t+1 lies `num_envs` slots on."""

    def __init__(self, capacity: int, num_envs: int, obs_shape: tuple[int, ...],
                 obs_dtype: np.dtype | type = np.float32, device: str | torch.device = "cpu",
                 seed: int = 0):
        slots = max(capacity // num_envs, 1) * num_envs  # whole env steps, so strides line up
        self.base = ReplayBuffer(slots, obs_shape, (), obs_dtype=obs_dtype, act_dtype=np.int64,
                                 device=device, seed=seed)
        self.num_envs = num_envs
        self.num_slots = slots
        self.ends = torch.zeros(slots, dtype=torch.float32)  # terminated or truncated
        self.n_step = 1  # set by the sampler: how many newest steps are still incomplete
        self._arange = torch.arange(num_envs)
        self._all_transitions = torch.ones(num_envs, dtype=torch.bool)
        # NumPy views of the same (CPU) storage: writing one env step through them costs ~1 µs a
        # column, a torch slice assignment ~10 µs (its dispatch dominates at these sizes)
        b = self.base
        self._columns = tuple(t.numpy() for t in (b.obs, b.next_obs, b.act, b.rew, b.terminated,
                                                  self.ends))

    def filled(self) -> int:
        return len(self.base)

    def add(self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
            terminated: np.ndarray, truncated: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Store one env step of all envs; returns (written slots, which are transitions)."""
        b, n = self.base, self.num_envs
        pos = b.advance(n)  # the base ring owns its cursor
        # slots pos..pos+n never wrap (num_slots is a multiple of n), so plain slice copies do
        rows = slice(pos, pos + n)
        obs_, next_obs_, act_, rew_, terminated_, ends_ = self._columns
        obs_[rows] = np.asarray(obs).reshape(obs_[rows].shape)  # NumPy casts to the store's dtype
        next_obs_[rows] = np.asarray(next_obs).reshape(obs_[rows].shape)
        act_[rows] = np.asarray(act).reshape(n)
        rew_[rows] = rew
        terminated_[rows] = terminated
        ends_[rows] = np.logical_or(terminated, truncated)
        return self._arange + pos, self._all_transitions

    def break_episodes(self) -> None:
        """The envs were reset mid-episode (resume): end the pending windows as truncations."""
        if len(self.base):
            idx = (self.base.pos - 1 - torch.arange(self.num_envs)) % self.num_slots
            self.ends[idx] = 1.0

    def sampleable(self, idx: torch.Tensor) -> torch.Tensor:
        # the newest (n−1) env steps have no complete n-step window yet
        age = (self.base.pos - 1 - idx) % self.num_slots
        return (idx < len(self.base)) & (age >= (self.n_step - 1) * self.num_envs)

    def gather(self, idx: torch.Tensor, gamma: float, n_step: int) -> tuple[Batch, torch.Tensor]:
        b = self.base
        if n_step == 1:
            batch = b.batch(idx)
            return batch, torch.full(idx.shape, gamma, device=b.device)
        ret, last, steps = n_step_indices(idx, b.rew, self.ends, self.num_envs, self.num_slots,
                                          n_step, gamma)
        dev = b.device
        batch = Batch(obs=b.obs[idx].to(dev), act=b.act[idx].to(dev), rew=ret.to(dev),
                      next_obs=b.next_obs[last].to(dev), terminated=b.terminated[last].to(dev))
        return batch, (gamma**steps).to(dev)

    def state_dict(self) -> dict:
        return {"base": self.base.state_dict(), "ends": self.ends[: len(self.base)].clone()}

    def load_state_dict(self, state: dict) -> None:
        self.base.load_state_dict(state["base"])
        self.ends[: len(state["ends"])] = state["ends"]
