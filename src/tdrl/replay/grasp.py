"""GA-DDPG's replay: grasping steps with expert and goal labels, episodes, hindsight goals.

Every stored step carries, besides (s, a, r, s', d):
- ``expert_act`` a*_t and ``has_expert``: the expert's action label for s_t (DAgger on learner
  states, the clean label on DART-perturbed expert states);
- ``goal`` g_t (4, 4) and ``has_goal``: the grasp the episode should end in, relative to the EE
  at s_t: the expert's g*_t = T_ee_t⁻¹ T_grasp, or the hindsight goal T_ee_t⁻¹ T_ee_T of a
  successful episode where no expert label exists (`hindsight_goals`).

Two buffers (Wang et al. 2021, Sec. 3.3): D_expert holds the offline demonstrations, D_online
the agent's own roll-outs; `MixedSampler` draws a fixed fraction of every batch from each.
Points are stored as float16 (≈ 0.1 mm resolution within 0.25 m, ample at 4 mm voxels) to halve
the memory of the largest arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import torch

from tdrl.envs.grasp import geometry as geo  # NumPy only: no PyBullet import
from tdrl.replay.uniform import uniform_indices


class PointObs(NamedTuple):
    points: torch.Tensor  # (B, N, 3) object cloud in the EE frame; (B, N, 4) with point_age
    time_left: torch.Tensor  # (B, 1) (T − t)/T
    gripper_points: torch.Tensor | None  # (B, 6, 3) control points, or None when not observed


class GraspBatch(NamedTuple):
    obs: PointObs
    act: torch.Tensor  # (B, 6) executed action, normalised to [-1, 1]
    rew: torch.Tensor  # (B,)
    next_obs: PointObs
    terminated: torch.Tensor  # (B,) 1.0 where s' is terminal (the grasp was attempted)
    expert_act: torch.Tensor  # (B, 6) a*_t, valid where has_expert
    has_expert: torch.Tensor  # (B,) 1.0 where a*_t exists
    goal: torch.Tensor  # (B, 4, 4) g_t relative to the EE at s_t, valid where has_goal
    has_goal: torch.Tensor  # (B,) 1.0 where g_t exists


def obs_to_tensors(obs: dict[str, np.ndarray], device: torch.device | str = "cpu") -> PointObs:
    """One env observation → a batch of one."""
    gp = obs.get("gripper_points")
    return PointObs(
        torch.as_tensor(obs["points"], dtype=torch.float32, device=device)[None],
        torch.as_tensor(obs["time_left"], dtype=torch.float32, device=device)[None],
        None if gp is None else torch.as_tensor(gp, dtype=torch.float32, device=device)[None])


def hindsight_goals(ee_poses: np.ndarray, final_pose: np.ndarray) -> np.ndarray:
    """g_t = T_ee_t⁻¹ T_ee_T for every step: the pose the episode actually grasped at, seen
    from each step's EE. ee_poses (T, 4, 4) world-frame, final_pose (4, 4) → (T, 4, 4)."""
    rot_t = np.transpose(ee_poses[:, :3, :3], (0, 2, 1))
    inv = np.tile(np.eye(4), (len(ee_poses), 1, 1))
    inv[:, :3, :3] = rot_t
    inv[:, :3, 3] = -np.einsum("tij,tj->ti", rot_t, ee_poses[:, :3, 3])
    return inv @ final_pose


@dataclass
class Episode:
    """One roll-out, step-aligned lists (length T) plus the final observation."""

    obs: list[dict[str, np.ndarray]] = field(default_factory=list)
    act: list[np.ndarray] = field(default_factory=list)
    rew: list[float] = field(default_factory=list)
    expert_act: list[np.ndarray | None] = field(default_factory=list)
    goal: list[np.ndarray | None] = field(default_factory=list)
    ee_pose: list[np.ndarray] = field(default_factory=list)
    final_obs: dict[str, np.ndarray] | None = None
    final_pose: np.ndarray | None = None  # commanded EE pose of the last step: where it closed
    success: bool = False
    expert_driven: bool = False

    def __len__(self) -> int:
        return len(self.act)


class GraspReplay:
    """FIFO replay of grasping steps with expert and goal labels (uniform, seeded sampling)."""

    def __init__(self, capacity: int, num_points: int, gripper_points: bool, seed: int = 0,
                 point_dim: int = 3):
        self.capacity, self.num_points, self.has_gripper = int(capacity), num_points, gripper_points
        c, n = self.capacity, num_points
        # point_dim 4: the env's point_age column (whole steps, exact in float16)
        self.points = torch.zeros((c, n, point_dim), dtype=torch.float16)
        self.next_points = torch.zeros((c, n, point_dim), dtype=torch.float16)
        self.time_left = torch.zeros((c, 1))
        self.next_time_left = torch.zeros((c, 1))
        self.act = torch.zeros((c, 6))
        self.rew = torch.zeros(c)
        self.terminated = torch.zeros(c)
        self.expert_act = torch.zeros((c, 6))
        self.has_expert = torch.zeros(c)
        self.goal = torch.eye(4).repeat(c, 1, 1)
        self.has_goal = torch.zeros(c)
        # the env's control points are a constant of the gripper: stored once, not per step
        self.gripper_points = torch.as_tensor(geo.gripper_control_points(), dtype=torch.float32)
        self.pos = self.size = 0
        self.generator = torch.Generator().manual_seed(seed)

    def __len__(self) -> int:
        return self.size

    def add_episode(self, ep: Episode) -> None:
        n = len(ep)
        nxt = [*ep.obs[1:], ep.final_obs]
        idx = (self.pos + torch.arange(n)) % self.capacity
        self.points[idx] = torch.as_tensor(np.stack([o["points"] for o in ep.obs])).half()
        self.next_points[idx] = torch.as_tensor(np.stack([o["points"] for o in nxt])).half()
        self.time_left[idx] = torch.as_tensor(np.stack([o["time_left"] for o in ep.obs]))
        self.next_time_left[idx] = torch.as_tensor(np.stack([o["time_left"] for o in nxt]))
        self.act[idx] = torch.as_tensor(np.stack(ep.act), dtype=torch.float32)
        self.rew[idx] = torch.as_tensor(ep.rew, dtype=torch.float32)
        term = torch.zeros(n)
        term[-1] = 1.0  # the env only terminates (grasp attempted); it never truncates
        self.terminated[idx] = term
        zero = np.zeros(6, np.float32)
        self.expert_act[idx] = torch.as_tensor(np.stack(
            [a if a is not None else zero for a in ep.expert_act]), dtype=torch.float32)
        self.has_expert[idx] = torch.tensor([float(a is not None) for a in ep.expert_act])
        self.goal[idx] = torch.as_tensor(np.stack(
            [g if g is not None else np.eye(4) for g in ep.goal]), dtype=torch.float32)
        self.has_goal[idx] = torch.tensor([float(g is not None) for g in ep.goal])
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample_indices(self, batch_size: int) -> torch.Tensor:
        return uniform_indices(self.size, batch_size, self.generator)

    def batch(self, idx: torch.Tensor) -> GraspBatch:
        b = len(idx)
        gp = self.gripper_points.expand(b, 6, 3) if self.has_gripper else None
        return GraspBatch(
            obs=PointObs(self.points[idx].float(), self.time_left[idx], gp),
            act=self.act[idx], rew=self.rew[idx],
            next_obs=PointObs(self.next_points[idx].float(), self.next_time_left[idx], gp),
            terminated=self.terminated[idx], expert_act=self.expert_act[idx],
            has_expert=self.has_expert[idx], goal=self.goal[idx], has_goal=self.has_goal[idx])

    def sample(self, batch_size: int) -> GraspBatch:
        return self.batch(self.sample_indices(batch_size))

    _ARRAYS = ("points", "next_points", "time_left", "next_time_left", "act", "rew", "terminated",
               "expert_act", "has_expert", "goal", "has_goal")

    def state_dict(self) -> dict[str, Any]:
        n = self.size
        return {**{k: getattr(self, k)[:n].clone() for k in self._ARRAYS}, "pos": self.pos,
                "size": n, "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        n = int(state["size"])
        if n > self.capacity:
            raise ValueError(f"saved buffer holds {n} steps, capacity is {self.capacity}")
        if state["points"].shape[1:2] != self.points.shape[1:2]:
            raise ValueError(f"saved buffer has {state['points'].shape[1]} points per cloud, this "
                             f"config {self.num_points}; keep env_kwargs.num_points")
        if state["points"].shape[2:] != self.points.shape[2:]:
            raise ValueError(f"saved buffer has {state['points'].shape[2]} values per point, this "
                             f"env {self.points.shape[2]}; collect the data with the same "
                             f"env_kwargs.point_age")
        for k in self._ARRAYS:
            getattr(self, k)[:n] = state[k]
        self.pos, self.size = int(state["pos"]) % self.capacity, n
        self.generator.set_state(state["generator"])


def cat_batches(a: GraspBatch, b: GraspBatch) -> GraspBatch:
    def cat(x: Any, y: Any) -> Any:
        if isinstance(x, PointObs):
            return PointObs(*(cat(u, v) for u, v in zip(x, y, strict=True)))
        return None if x is None else torch.cat([x, y])
    return GraspBatch(*(cat(x, y) for x, y in zip(a, b, strict=True)))


class MixedSampler:
    """Batches with a fixed share from each buffer: round(B · online_fraction) online steps
    (none while D_online is empty), the rest expert demonstrations."""

    def __init__(self, expert: GraspReplay, online: GraspReplay, online_fraction: float):
        self.expert, self.online, self.online_fraction = expert, online, online_fraction

    def split(self, batch_size: int) -> tuple[int, int]:
        """(expert, online) counts of one batch."""
        n_online = round(batch_size * self.online_fraction) if len(self.online) else 0
        if len(self.expert) == 0:
            n_online = batch_size
        return batch_size - n_online, n_online

    def sample(self, batch_size: int) -> GraspBatch:
        n_expert, n_online = self.split(batch_size)
        if n_online == 0:
            return self.expert.sample(n_expert)
        if n_expert == 0:
            return self.online.sample(n_online)
        return cat_batches(self.expert.sample(n_expert), self.online.sample(n_online))

