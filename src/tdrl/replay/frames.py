"""A memory-lean replay for stacked image observations (Atari).

`FrameReplay` stores each 84×84 uint8 frame once. A slot holds the newest frame of s, the action,
reward and flags; the stack of s is rebuilt from the previous 3 slots on sampling, clamped at the
episode's first frame (the env pads a new episode's stack with its reset frame, so do we). s' is
the next slot; at an episode end the true final frame gets a slot of its own (not a transition),
so a truncated episode still bootstraps from its real last observation. Slots whose frame
history was overwritten are not sampleable.
"""

from __future__ import annotations

import numpy as np
import torch

from tdrl.replay.nstep import n_step_indices
from tdrl.replay.uniform import Batch, check_fits_memory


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
        # one uint8 frame, int32 action, three float32 and two bool columns a slot
        check_fits_memory(self.num_slots, int(np.prod(frame_shape)) + 18)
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
            self._reset_env(env, obs[env])
        self.started = True

    def _reset_env(self, env: int, obs: np.ndarray) -> None:
        if self.started:  # interrupted episode (resume): its last step ends as a truncation
            prev = self._slot(env, int(self.cursor[env]) - 1)
            if self.valid[prev]:  # the current frame stays as that episode's final frame
                self.ends[prev] = 1.0
        else:
            self.cursor[env] = -1
        self._write_frame(env, obs[-1], first=True)

    def restart(self, obs: np.ndarray) -> None:
        """The envs were reset by the loop (seeded). Where an episode has just ended, the
        autoreset's first frame (not used by any transition yet) is replaced by the new one;
        elsewhere (a run's start, or several envs resumed mid-episode) as `reset`."""
        for env in range(self.num_envs):
            slot = self._slot(env, int(self.cursor[env]))
            if self.started and self.first[slot] and not self.valid[slot]:
                self.frames[slot] = torch.from_numpy(np.asarray(obs[env][-1]))
            else:
                self._reset_env(env, obs[env])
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
