"""Samplers over slot memories: uniform, and proportional prioritised replay.

`SumTree` + proportional prioritised replay (Schaul et al. 2016): P(i) = p_i^α / Σ_k p_k^α,
importance weights w_i = (N P(i))^−β / max_j w_j, β annealed to 1.
"""

from __future__ import annotations

import numpy as np
import torch

from tdrl.replay.frames import FrameReplay
from tdrl.replay.nstep import Sample, SlotMemory


class UniformSampler:
    """Every sampleable slot equally likely (the 2013/2015 papers' replay)."""

    def __init__(self, memory: SlotMemory, seed: int = 0):
        self.memory = memory
        self.generator = torch.Generator().manual_seed(seed)

    def draw(self, batch_size: int) -> torch.Tensor:
        if isinstance(self.memory, FrameReplay):  # per-env rings
            idx = self.memory.draw_uniform(batch_size, self.generator)
        else:
            idx = torch.randint(0, self.memory.filled(), (batch_size,), generator=self.generator)
        ok = self.memory.sampleable(idx)
        if not bool(ok.all()):  # rejection: exact uniform over sampleable slots
            idx[~ok] = self.draw(int((~ok).sum()))
        return idx

    def sample(self, batch_size: int, gamma: float, n_step: int) -> Sample:
        idx = self.draw(batch_size)
        batch, discount = self.memory.gather(idx, gamma, n_step)
        return Sample(batch, discount, None, idx)

    def added(self, slots: torch.Tensor, is_transition: torch.Tensor) -> None:
        pass

    def update_priorities(self, idx: torch.Tensor, td_abs: torch.Tensor) -> None:
        pass

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])


class SumTree:
    """Binary tree whose inner nodes hold the sum of their children; leaves hold priorities.

    `find(u)` walks from the root to the leaf whose prefix-sum interval contains u, so a leaf is
    found with probability p_i / Σ p. Batched: all updates and searches are vectorised.
    """

    def __init__(self, size: int):
        self.size = size
        self.leaves = 1 << max(size - 1, 1).bit_length()
        self.tree = np.zeros(2 * self.leaves, dtype=np.float64)  # node 1 is the root

    @property
    def total(self) -> float:
        return float(self.tree[1])

    def __getitem__(self, idx: np.ndarray) -> np.ndarray:
        return self.tree[self.leaves + np.asarray(idx)]

    def update(self, idx: np.ndarray, values: np.ndarray) -> None:
        nodes = self.leaves + np.asarray(idx, dtype=np.int64)
        self.tree[nodes] = values  # for repeated indices the last value wins
        nodes = np.unique(nodes // 2)
        while nodes[0] >= 1:
            self.tree[nodes] = self.tree[2 * nodes] + self.tree[2 * nodes + 1]
            if nodes[0] == 1:
                break
            nodes = np.unique(nodes // 2)

    def find(self, u: np.ndarray) -> np.ndarray:
        node = np.ones(len(u), dtype=np.int64)
        u = np.asarray(u, dtype=np.float64).copy()
        while node[0] < self.leaves:
            left = self.tree[2 * node]
            right = u >= left
            u -= left * right
            node = 2 * node + right
        return np.minimum(node - self.leaves, self.size - 1)


class PrioritizedSampler:
    """Proportional prioritised replay (Schaul et al. 2016, Alg. 1) over a memory's slots."""

    def __init__(self, memory: SlotMemory, alpha: float, beta_start: float, eps: float,
                 seed: int = 0):
        self.memory, self.alpha, self.beta, self.eps = memory, alpha, beta_start, eps
        self.tree = SumTree(memory.num_slots)
        self.max_priority = 1.0  # new transitions get the max so each is replayed at least once
        self.rng = np.random.default_rng(seed)

    def added(self, slots: torch.Tensor, is_transition: torch.Tensor) -> None:
        p = np.where(is_transition.numpy(), self.max_priority**self.alpha, 0.0)
        self.tree.update(slots.numpy(), p)

    def draw(self, batch_size: int) -> np.ndarray:
        total = self.tree.total
        # stratified: one draw from each of batch_size equal segments of the total
        u = (np.arange(batch_size) + self.rng.random(batch_size)) * (total / batch_size)
        idx = self.tree.find(u)
        ok = self.memory.sampleable(torch.from_numpy(idx)).numpy() & (self.tree[idx] > 0)
        while not ok.all():  # rejection keeps P(i) ∝ p_i over the sampleable slots
            bad = np.flatnonzero(~ok)
            idx[bad] = self.tree.find(self.rng.random(len(bad)) * total)
            ok[bad] = (self.memory.sampleable(torch.from_numpy(idx[bad])).numpy()
                       & (self.tree[idx[bad]] > 0))
        return idx

    def sample(self, batch_size: int, gamma: float, n_step: int) -> Sample:
        idx = self.draw(batch_size)
        p = self.tree[idx]
        # w_i = (N P(i))^−β / max_j w_j: N and Σp cancel in the ratio to the batch's max weight
        w = (p / p.min()) ** -self.beta
        batch, discount = self.memory.gather(torch.from_numpy(idx), gamma, n_step)
        weights = torch.as_tensor(w, dtype=torch.float32, device=discount.device)
        return Sample(batch, discount, weights, torch.from_numpy(idx))

    def update_priorities(self, idx: torch.Tensor, td_abs: torch.Tensor) -> None:
        """p_i ← |δ_i| + ε (one host transfer per update: PER needs the values on the CPU)."""
        p = td_abs.detach().double().cpu().numpy() + self.eps
        self.max_priority = max(self.max_priority, float(p.max()))
        self.tree.update(idx.numpy(), p**self.alpha)

    def state_dict(self) -> dict:
        return {"tree": self.tree.tree.copy(), "max_priority": self.max_priority,
                "beta": self.beta, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        self.tree.tree[:] = np.asarray(state["tree"])
        self.max_priority, self.beta = float(state["max_priority"]), float(state["beta"])
        self.rng.bit_generator.state = state["rng"]
