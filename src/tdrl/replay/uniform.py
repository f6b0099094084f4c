"""Uniform replay: the lecture's D of (s, a, r, s', d) transitions, and the `Batch` it returns.

`Batch` names the lecture's transition (s, a, r, s', d) with d split honestly: only
`terminated` stops bootstrapping; a time-limit truncation is stored with terminated = 0 and its
true final observation as s', so the target still uses γ Q(s', ·).
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np
import torch

from tdrl.errors import UserError


class Batch(NamedTuple):
    obs: torch.Tensor  # (B, *obs_shape)
    act: torch.Tensor  # (B, *act_shape)
    rew: torch.Tensor  # (B,)
    next_obs: torch.Tensor  # (B, *obs_shape)
    terminated: torch.Tensor  # (B,) 1.0 where s' is terminal: no bootstrap


_TORCH_DTYPES = {np.dtype(np.float32): torch.float32, np.dtype(np.float64): torch.float32,
                 np.dtype(np.uint8): torch.uint8, np.dtype(np.int64): torch.int64,
                 np.dtype(np.int32): torch.int64, np.dtype(np.bool_): torch.bool}


def torch_dtype(dtype: np.dtype | type) -> torch.dtype:
    """Storage dtype for a NumPy dtype (float64 observations are stored as float32)."""
    return _TORCH_DTYPES.get(np.dtype(dtype), torch.float32)


def physical_memory() -> int | None:
    """Bytes of RAM of this computer (None where the OS does not say)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def check_fits_memory(capacity: int, bytes_per_transition: int) -> None:
    """A UserError before allocating a buffer larger than 80% of the RAM: torch.zeros would
    otherwise be killed by the OS, with no message (an image key of a Dict observation is
    stored as float32, 4 bytes a pixel, twice: s and s')."""
    total, need = physical_memory(), capacity * bytes_per_transition
    if total is not None and need > 0.8 * total:
        fits = max(1, int(0.5 * total / bytes_per_transition))
        raise UserError(f"a replay buffer of {capacity:,} transitions needs {need / 1e9:.1f} GB, "
                        f"more than this computer's {total / 1e9:.0f} GB of memory allows; pass "
                        f"--buffer-size {fits:,} or less")


def uniform_indices(size: int, batch_size: int, generator: torch.Generator) -> torch.Tensor:
    """`batch_size` slots drawn uniformly (with replacement) from the first `size`."""
    if size == 0:
        raise RuntimeError("cannot sample from an empty replay buffer")
    return torch.randint(0, size, (batch_size,), generator=generator)


class ReplayBuffer:
    """Uniform FIFO replay buffer D of fixed capacity, stored as preallocated tensors.

    Transitions from `num_envs` parallel envs are added as one (N, ...) slab per env step; when
    full, the oldest are overwritten (ring buffer). Sampling draws indices uniformly with its own
    seeded torch.Generator, so a run's batches depend only on its seed.
    """

    def __init__(self, capacity: int, obs_shape: tuple[int, ...], act_shape: tuple[int, ...],
                 obs_dtype: np.dtype | type = np.float32, act_dtype: np.dtype | type = np.float32,
                 device: torch.device | str = "cpu", storage_device: torch.device | str = "cpu",
                 seed: int = 0):
        if capacity < 1:
            raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.device = torch.device(device)
        store = torch.device(storage_device)
        obs_bytes = int(np.prod(obs_shape)) * torch.empty((), dtype=torch_dtype(obs_dtype)).element_size()
        check_fits_memory(capacity, 2 * obs_bytes + 4 * (int(np.prod(act_shape)) + 2))
        self.obs = torch.zeros((capacity, *obs_shape), dtype=torch_dtype(obs_dtype), device=store)
        self.next_obs = torch.zeros_like(self.obs)
        self.act = torch.zeros((capacity, *act_shape), dtype=torch_dtype(act_dtype), device=store)
        self.rew = torch.zeros(capacity, dtype=torch.float32, device=store)
        self.terminated = torch.zeros(capacity, dtype=torch.float32, device=store)
        self.pos = 0  # next slot to write
        self.size = 0
        self.generator = torch.Generator(device="cpu").manual_seed(seed)

    def __len__(self) -> int:
        return self.size

    def add(self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
            terminated: np.ndarray) -> None:
        """Store N transitions; `next_obs` must be the true s' (final obs at episode ends)."""
        n = len(rew)
        if n > self.capacity:
            raise ValueError(f"cannot add {n} transitions to a buffer of capacity {self.capacity}")
        columns = (
            (self.obs, np.asarray(obs)),
            (self.next_obs, np.asarray(next_obs)),
            (self.act, np.asarray(act).reshape(n, *self.act.shape[1:])),
            (self.rew, np.asarray(rew, dtype=np.float32)),
            (self.terminated, np.asarray(terminated, dtype=np.float32)),
        )
        # slice copies, split in two where the ring wraps: indexing with an index tensor
        # (index_put) costs several times more per env step
        pos = self.advance(n)
        head = min(n, self.capacity - pos)
        for store, values in columns:
            src = torch.from_numpy(np.ascontiguousarray(values))
            store[pos:pos + head] = src[:head]
            if head < n:
                store[:n - head] = src[head:]

    def advance(self, n: int) -> int:
        """Claim the next n slots (the ring's cursor moves on); returns the first one's index.
        Callers that write the columns themselves (`VectorReplay`) go through here too."""
        pos = self.pos
        self.pos = (pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)
        return pos

    def sample_indices(self, batch_size: int) -> torch.Tensor:
        return uniform_indices(self.size, batch_size, self.generator)

    def batch(self, idx: torch.Tensor) -> Batch:
        dev = self.device
        return Batch(
            obs=self.obs[idx].to(dev, non_blocking=True),
            act=self.act[idx].to(dev, non_blocking=True),
            rew=self.rew[idx].to(dev, non_blocking=True),
            next_obs=self.next_obs[idx].to(dev, non_blocking=True),
            terminated=self.terminated[idx].to(dev, non_blocking=True),
        )

    def sample(self, batch_size: int) -> Batch:
        return self.batch(self.sample_indices(batch_size))

    def state_dict(self) -> dict:
        """Contents up to `size` plus cursors and the sampling RNG (for exact resume)."""
        n = self.size
        return {"obs": self.obs[:n].clone(), "next_obs": self.next_obs[:n].clone(),
                "act": self.act[:n].clone(), "rew": self.rew[:n].clone(),
                "terminated": self.terminated[:n].clone(), "pos": self.pos, "size": n,
                "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        n = int(state["size"])
        if n > self.capacity:
            raise ValueError(f"saved buffer holds {n} transitions, capacity is {self.capacity}")
        for key in ("obs", "next_obs", "act", "rew", "terminated"):
            getattr(self, key)[:n] = state[key].to(getattr(self, key).device)
        self.pos, self.size = int(state["pos"]), n
        self.generator.set_state(state["generator"])
