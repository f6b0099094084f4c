"""Batched, differentiable torch twins of `geometry`'s NumPy pose math (GA-DDPG's losses).

Same conventions as `geometry`: poses are 4×4 ``T_a_b``, an action is an EE-frame delta
``Δ = [[R(ω), t], [0, 1]]`` scaled into [-1, 1]. Every function takes a leading batch axis B;
`tests/test_geometry_torch.py` checks each against its NumPy twin (or, for `approach_target`,
`expert.approach_target`) to 1e-6.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F

from tdrl.envs.grasp import geometry as geo

if TYPE_CHECKING:  # the expert imports the simulator; the math needs only its settings
    from tdrl.envs.grasp.expert import ExpertConfig


def gripper_control_points(device: torch.device | str = "cpu") -> torch.Tensor:
    """`geometry.gripper_control_points` as float32 (6, 3): the points L_POSE compares."""
    return torch.as_tensor(geo.gripper_control_points(), dtype=torch.float32, device=device)


def skew(v: torch.Tensor) -> torch.Tensor:
    """[v]× (B, 3, 3) of vectors (B, 3)."""
    z = torch.zeros_like(v[:, 0])
    return torch.stack([z, -v[:, 2], v[:, 1], v[:, 2], z, -v[:, 0], -v[:, 1], v[:, 0], z],
                       dim=1).view(-1, 3, 3)


def rotvec_to_matrix(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues: R = I + (sin θ/θ) K + ((1 − cos θ)/θ²) K², K = [w]×; (B, 3) → (B, 3, 3).
    Taylor terms below 1e-4 rad keep the gradient finite at w = 0."""
    theta2 = (w * w).sum(dim=1, keepdim=True)[..., None]  # (B, 1, 1)
    theta = theta2.clamp_min(1e-12).sqrt()
    small = theta < 1e-4
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2.clamp_min(1e-12))
    k = skew(w)
    return torch.eye(3, dtype=w.dtype, device=w.device) + a * k + b * (k @ k)


def matrix_to_rotvec(rot: torch.Tensor) -> torch.Tensor:
    """Rotation vector θ·axis (B, 3) of rotation matrices (B, 3, 3), θ in [0, π]. The axis
    comes from the antisymmetric part, or near θ = π (where that part vanishes) from the
    symmetric one, R + Rᵀ − 2 cos θ I = 2 (1 − cos θ) axis axisᵀ."""
    cos = ((rot.diagonal(dim1=1, dim2=2).sum(dim=1) - 1.0) / 2.0).clamp(-1.0, 1.0)
    theta = torch.acos(cos)
    sin_axis = 0.5 * torch.stack([rot[:, 2, 1] - rot[:, 1, 2], rot[:, 0, 2] - rot[:, 2, 0],
                                  rot[:, 1, 0] - rot[:, 0, 1]], dim=1)  # sin θ · axis
    sin = torch.sin(theta)
    general = sin_axis * torch.where(sin > 1e-6, theta / sin.clamp_min(1e-6),
                                     1.0 + theta * theta / 6.0)[:, None]
    sym = 0.5 * (rot + rot.transpose(1, 2)) - cos[:, None, None] * torch.eye(
        3, dtype=rot.dtype, device=rot.device)  # (1 − cos θ) axis axisᵀ
    column = sym.diagonal(dim1=1, dim2=2).argmax(dim=1)
    axis = F.normalize(sym[torch.arange(len(rot), device=rot.device), :, column], dim=1)
    axis = axis * torch.where((axis * sin_axis).sum(dim=1) < 0.0, -1.0, 1.0)[:, None]
    return torch.where((cos < -0.9)[:, None], axis * theta[:, None], general)


def rot6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """6D rotation (B, 6) → R (B, 3, 3) by Gram–Schmidt of its two columns (Zhou et al. 2019)."""
    b1 = F.normalize(x[:, :3], dim=1)
    a2 = x[:, 3:6]
    b2 = F.normalize(a2 - (b1 * a2).sum(dim=1, keepdim=True) * b1, dim=1)
    return torch.stack([b1, b2, torch.cross(b1, b2, dim=1)], dim=2)


def action_to_pose(act: torch.Tensor, max_translation: float, max_rotation: float
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """Δ(a) as (R (B, 3, 3), t (B, 3)): the EE-frame delta an action (B, 6) in [-1, 1]
    commands (`geometry.action_to_delta`, without its clip: policy and labels are in range)."""
    return rotvec_to_matrix(act[:, 3:] * max_rotation), act[:, :3] * max_translation


def goal_to_pose(goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A goal head's output (B, 9) = (t, 6D rotation) → (R, t)."""
    return rot6d_to_matrix(goal[:, 3:]), goal[:, :3]


def delta_to_action(delta: torch.Tensor, max_translation: float, max_rotation: float
                    ) -> torch.Tensor:
    """`geometry.delta_to_action`: the action (B, 6) in [-1, 1] towards deltas (B, 4, 4),
    translation and rotation shrunk together so a clipped action keeps its direction."""
    raw = torch.cat([delta[:, :3, 3] / max_translation,
                     matrix_to_rotvec(delta[:, :3, :3]) / max_rotation], dim=1)
    return raw / raw.abs().amax(dim=1, keepdim=True).clamp_min(1.0)


def in_corridor(goal: torch.Tensor, expert: ExpertConfig) -> torch.Tensor:
    """`expert.in_corridor` (B,) bool for goals g = T_ee⁻¹ T_grasp (B, 4, 4)."""
    rot, t = goal[:, :3, :3], goal[:, :3, 3]
    ee_in_grasp = -(rot.transpose(1, 2) @ t[:, :, None])[:, :, 0]  # the EE seen from the grasp
    lateral, along = ee_in_grasp[:, :2].norm(dim=1), ee_in_grasp[:, 2]
    angle = matrix_to_rotvec(rot).norm(dim=1)
    return ((lateral < expert.corridor_radius) & (angle < np.deg2rad(expert.corridor_angle_deg))
            & (along > -expert.standoff - 0.03) & (along < 0.01))


def approach_target(goal: torch.Tensor, expert: ExpertConfig) -> torch.Tensor:
    """`expert.approach_target` (B, 4, 4): the grasp inside its approach corridor, else the
    point of the approach axis at the EE's own depth (clamped between pre-grasp and grasp),
    oriented like the grasp."""
    rot, t = goal[:, :3, :3], goal[:, :3, 3]
    along = -(rot[:, :, 2] * t).sum(dim=1)  # the EE's depth on the grasp's approach axis
    depth = along.clamp(-expert.standoff, 0.0)
    target = goal.clone()
    target[:, :3, 3] = torch.where(in_corridor(goal, expert)[:, None], t,
                                   t + rot[:, :, 2] * depth[:, None])
    return target


def approach_action(goal: torch.Tensor, expert: ExpertConfig, max_translation: float,
                    max_rotation: float) -> torch.Tensor:
    """The goal-directed DAgger label (B, 6) towards goals (B, 4, 4), as
    `geometry.delta_to_action(expert.approach_target(g))` gives it one goal at a time."""
    return delta_to_action(approach_target(goal, expert), max_translation, max_rotation)


def transform_points(rot: torch.Tensor, t: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Points (P, 3) under poses (R (B, 3, 3), t (B, 3)) → (B, P, 3)."""
    return points @ rot.transpose(1, 2) + t[:, None]


def control_point_distance(rot_a: torch.Tensor, t_a: torch.Tensor, rot_b: torch.Tensor,
                           t_b: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """`geometry.control_point_distance` (B,): mean over the control points p (P, 3) of
    ‖(R_a p + t_a) − (R_b p + t_b)‖₁, metres."""
    diff = transform_points(rot_a, t_a, points) - transform_points(rot_b, t_b, points)
    return diff.abs().sum(dim=2).mean(dim=1)


def control_point_rms(pose: torch.Tensor, poses: torch.Tensor, points: torch.Tensor
                      ) -> torch.Tensor:
    """`geometry.control_point_rms` (B,): RMS distance of the control points at `pose`
    (4, 4) and at each of `poses` (B, 4, 4), the expert's nearness of grasps."""
    at_pose = points @ pose[:3, :3].T + pose[:3, 3]
    at_poses = transform_points(poses[:, :3, :3], poses[:, :3, 3], points)
    return (at_poses - at_pose).square().sum(dim=2).mean(dim=1).sqrt()
