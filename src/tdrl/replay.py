"""Replay memories for DQN: n-step returns, prioritised sampling, and a memory-lean frame store.

Every memory here is a ring of *slots* that can be sampled by index, plus the same two
samplers on top:

- `VectorReplay` wraps `tdrl.buffers.ReplayBuffer` (composition) for vector observations and adds
  the per-transition `ends` flag (terminated or truncated) that n-step returns need.
- `FrameReplay` stores each 84×84 uint8 frame once. A slot holds the newest frame of s, the action,
  reward and flags; the stack of s is rebuilt from the previous 3 slots on sampling, clamped at the
  episode's first frame (the env pads a new episode's stack with its reset frame, so do we). s' is
  the next slot; at an episode end the true final frame gets a slot of its own (not a transition),
  so a truncated episode still bootstraps from its real last observation.
- `SumTree` + proportional prioritised replay (Schaul et al. 2016): P(i) = p_i^α / Σ_k p_k^α,
  importance weights w_i = (N P(i))^−β / max_j w_j, β annealed to 1.

n-step returns (Sutton & Barto §7.1) are computed when sampling, from the stored 1-step data:
    R = Σ_{k<m} γ^k r_{t+k},  s' = s_{t+m},  discount = γ^m,  m = min(n, steps to episode end),
so changing n never changes what is stored. Slots whose n-step window is not complete yet, or
whose frame history was overwritten, are not sampleable; samplers draw again for those
(rejection keeps the distribution exact over the sampleable slots).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np
import torch

from tdrl.buffers import Batch, ReplayBuffer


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
        b, n, pos = self.base, self.num_envs, self.base.pos
        # slots pos..pos+n never wrap (num_slots is a multiple of n), so plain slice copies do
        rows = slice(pos, pos + n)
        obs_, next_obs_, act_, rew_, terminated_, ends_ = self._columns
        obs_[rows] = np.asarray(obs).reshape(obs_[rows].shape)  # NumPy casts to the store's dtype
        next_obs_[rows] = np.asarray(next_obs).reshape(obs_[rows].shape)
        act_[rows] = np.asarray(act).reshape(n)
        rew_[rows] = rew
        terminated_[rows] = terminated
        ends_[rows] = np.logical_or(terminated, truncated)
        b.pos = (pos + n) % self.num_slots
        b.size = min(b.size + n, self.num_slots)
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


# ---- frames --------------------------------------------------------------------------------


class FrameReplay:
    """Atari memory: one uint8 frame per slot, per-env rings, stacks rebuilt when sampling.

    Per slot: frame (84×84 = 7,056 B), act, rew, terminated, ends (4 B each), first, valid
    (1 B each) = 7,074 B, so 1M transitions take 7.07 GB (6.59 GiB), plus one slot per episode
    for its final frame; storing stacked s and s' as float32 would take 32× that.
    """

    def __init__(self, capacity: int, num_envs: int, frame_shape: tuple[int, int],
                 stack: int = 4, device: str | torch.device = "cpu", seed: int = 0):
        per_env = max(capacity // num_envs, stack + 2)
        self.num_envs, self.per_env, self.stack = num_envs, per_env, stack
        self.num_slots = per_env * num_envs  # slot = env * per_env + position in env's ring
        self.device = torch.device(device)
        self.frames = torch.zeros((self.num_slots, *frame_shape), dtype=torch.uint8)
        self.act = torch.zeros(self.num_slots, dtype=torch.int32)
        self.rew = torch.zeros(self.num_slots, dtype=torch.float32)
        self.terminated = torch.zeros(self.num_slots, dtype=torch.float32)
        self.ends = torch.zeros(self.num_slots, dtype=torch.float32)  # episode ended after it
        self.first = torch.zeros(self.num_slots, dtype=torch.bool)  # reset frame of an episode
        self.valid = torch.zeros(self.num_slots, dtype=torch.bool)  # a transition starts here
        self.cursor = np.zeros(num_envs, dtype=np.int64)  # position of s_t's frame (no action yet)
        self.written = np.zeros(num_envs, dtype=np.int64)  # slots written per env (≤ per_env)
        self.started = False
        self.n_step = 1
        self.generator = torch.Generator().manual_seed(seed)

    def filled(self) -> int:
        return int(self.written.sum())

    def draw_uniform(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """n slots uniformly among the written ones of all envs' rings."""
        written = torch.from_numpy(self.written)
        cum = torch.cumsum(written, 0)
        j = torch.randint(0, int(cum[-1]), (n,), generator=generator)
        env = torch.searchsorted(cum, j, right=True)
        i = j - (cum[env] - written[env])  # i-th oldest written slot of that env
        oldest = torch.from_numpy(self.cursor)[env] + 1 - written[env]
        return env * self.per_env + (oldest + i) % self.per_env

    def _slot(self, env: int, pos: int) -> int:
        return env * self.per_env + pos % self.per_env

    def _write_frame(self, env: int, frame: np.ndarray, first: bool) -> int:
        self.cursor[env] = (self.cursor[env] + 1) % self.per_env
        slot = self._slot(env, int(self.cursor[env]))
        self.frames[slot] = torch.from_numpy(np.asarray(frame))
        self.first[slot], self.valid[slot] = first, False
        self.ends[slot] = 0.0
        self.written[env] = min(self.written[env] + 1, self.per_env)
        return slot

    def reset(self, obs: np.ndarray) -> None:
        """Start episodes from stacked reset observations (N, stack, H, W)."""
        for env in range(self.num_envs):
            if self.started:  # interrupted episode (resume): its last step ends as a truncation
                prev = self._slot(env, int(self.cursor[env]) - 1)
                if self.valid[prev]:  # the current frame stays as that episode's final frame
                    self.ends[prev] = 1.0
            else:
                self.cursor[env] = -1
            self._write_frame(env, obs[env][-1], first=True)
        self.started = True

    def add(self, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
            terminated: np.ndarray, truncated: np.ndarray, reset_obs: np.ndarray
            ) -> tuple[torch.Tensor, torch.Tensor]:
        """One env step for all envs. `next_obs` is the true s' (final obs at an episode's end),
        `reset_obs` the observation the env returned (the new episode's first where one ended).
        Returns (written slots, which of them are transitions) for the prioritised sampler."""
        slots, is_transition = [], []
        for env in range(self.num_envs):
            slot = self._slot(env, int(self.cursor[env]))
            self.act[slot], self.rew[slot] = int(act[env]), float(rew[env])
            self.terminated[slot] = float(terminated[env])
            done = bool(terminated[env] or truncated[env])
            self.ends[slot], self.valid[slot] = float(done), True
            slots.append(slot)
            is_transition.append(True)
            slots.append(self._write_frame(env, next_obs[env][-1], first=False))
            is_transition.append(False)
            if done:  # the final frame keeps its slot; the next episode starts in a new one
                slots.append(self._write_frame(env, reset_obs[env][-1], first=True))
                is_transition.append(False)
        return torch.tensor(slots), torch.tensor(is_transition)

    def stack_indices(self, idx: torch.Tensor) -> torch.Tensor:
        """(B, stack) slots of the frames of s at slots `idx`, oldest first, clamped at resets."""
        env, pos = idx // self.per_env, idx % self.per_env
        offsets = torch.arange(self.stack - 1, -1, -1)  # stack-1, ..., 0
        slots = env[:, None] * self.per_env + (pos[:, None] - offsets) % self.per_env
        for c in range(self.stack - 2, -1, -1):  # right to left: a reset frame pads what's older
            slots[:, c] = torch.where(self.first[slots[:, c + 1]], slots[:, c + 1], slots[:, c])
        return slots

    def sampleable(self, idx: torch.Tensor) -> torch.Tensor:
        env, pos = idx // self.per_env, idx % self.per_env
        cursor = torch.from_numpy(self.cursor)[env]
        written = torch.from_numpy(self.written)[env]
        ahead = (cursor - pos) % self.per_env  # how many slots newer than idx exist
        # the oldest `stack` slots may have lost their history to the ring's overwrites
        behind_ok = (written < self.per_env) | (ahead < self.per_env - self.stack)
        complete = ahead >= self.n_step  # n actions and the frame after them are written
        return self.valid[idx] & behind_ok & (complete | self._ends_within(idx, ahead))

    def _ends_within(self, idx: torch.Tensor, ahead: torch.Tensor) -> torch.Tensor:
        """An episode end inside the written part of the window also completes it."""
        env, pos = idx // self.per_env, idx % self.per_env
        found = torch.zeros(idx.shape, dtype=torch.bool)
        for k in range(self.n_step):
            slot = env * self.per_env + (pos + k) % self.per_env
            found |= (self.ends[slot] > 0) & (ahead > k)
        return found

    def gather(self, idx: torch.Tensor, gamma: float, n_step: int) -> tuple[Batch, torch.Tensor]:
        ret, last, steps = n_step_indices(idx, self.rew, self.ends, 1, self.num_slots, n_step,
                                          gamma)
        env, pos = last // self.per_env, last % self.per_env
        next_slot = env * self.per_env + (pos + 1) % self.per_env
        dev = self.device
        batch = Batch(obs=self.frames[self.stack_indices(idx)].to(dev),  # (B, 4, 84, 84) uint8
                      act=self.act[idx].long().to(dev), rew=ret.to(dev),
                      next_obs=self.frames[self.stack_indices(next_slot)].to(dev),
                      terminated=self.terminated[last].to(dev))
        return batch, (gamma**steps).to(dev)

    def state_dict(self) -> dict:
        return {k: getattr(self, k).clone() for k in
                ("frames", "act", "rew", "terminated", "ends", "first", "valid")} | {
            "cursor": self.cursor.copy(), "written": self.written.copy(), "started": self.started}

    def load_state_dict(self, state: dict) -> None:
        for k in ("frames", "act", "rew", "terminated", "ends", "first", "valid"):
            getattr(self, k).copy_(state[k])
        self.cursor = np.asarray(state["cursor"], dtype=np.int64).copy()
        self.written = np.asarray(state["written"], dtype=np.int64).copy()
        self.started = bool(state["started"])


# ---- samplers ------------------------------------------------------------------------------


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
