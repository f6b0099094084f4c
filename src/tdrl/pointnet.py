"""PointNet encoders and GA-DDPG's actor and critic (plain PyTorch, sized for a CPU).

PointNet (Qi et al. 2017) without its transform nets: one MLP shared by every point, then a
symmetric max-pool over the points, so the feature does not depend on the points' order. GA-DDPG
used PointNet++; on this project's CPU one update with it costs ≈ 48× more (GRASPING.md).

Per-point input: (x, y, z, is_gripper). The observed gripper control points are appended to the
object cloud as extra points labelled 1, so the network sees where its fingers are relative to
the object (the public code dropped them). The critic fuses the action *early*: a is broadcast
to every point and concatenated to its input; `fusion="late"` appends a to the pooled feature
instead. The remaining time (T − t)/T is appended to the pooled feature.

Heads return raw outputs; ga_ddpg.py turns them into poses:
- actor action head: a ∈ [-1, 1]^6 (tanh), the EE-frame delta (translation, rotation vector);
- both goal-auxiliary heads: 9 numbers, a translation (3, metres) and a 6D rotation (two columns
  of R before Gram–Schmidt, Zhou et al. 2019: continuous, unlike quaternions or Euler angles).
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

from tdrl.grasp_data import PointObs
from tdrl.nets import mlp

ACT_DIM = 6
GOAL_DIM = 9  # translation (3) + 6D rotation (6)


def point_features(obs: PointObs, action: torch.Tensor | None = None) -> torch.Tensor:
    """(B, N [+6], 4 [+6]): xyz + is_gripper label per point, the action broadcast if given."""
    pts = obs.points  # (B, N, 3)
    feats = torch.cat([pts, torch.zeros_like(pts[..., :1])], dim=-1)
    if obs.gripper_points is not None:
        gp = obs.gripper_points  # (B, 6, 3)
        feats = torch.cat([feats, torch.cat([gp, torch.ones_like(gp[..., :1])], dim=-1)], dim=1)
    if action is not None:  # early fusion: every point sees the action
        feats = torch.cat([feats, action[:, None, :].expand(-1, feats.shape[1], -1)], dim=-1)
    return feats


class PointNetEncoder(nn.Module):
    """Shared per-point MLP (ReLU after every layer) + max-pool: (B, N, C) → (B, widths[-1])."""

    def __init__(self, in_dim: int, widths: tuple[int, ...]):
        super().__init__()
        self.point_mlp = mlp((in_dim, *widths), output_activation=nn.ReLU)
        self.out_dim = widths[-1]

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.point_mlp(feats).max(dim=1).values


class GraspActor(nn.Module):
    """π_θ(s) with its own encoder; an action head and a goal-auxiliary head branch from the
    pooled feature, so the auxiliary loss shapes the encoder but never the action head."""

    def __init__(self, widths: tuple[int, ...], hidden: tuple[int, ...]):
        super().__init__()
        self.encoder = PointNetEncoder(4, widths)
        feat = self.encoder.out_dim + 1  # + time left
        self.action_head = mlp((feat, *hidden, ACT_DIM), output_activation=nn.Tanh)
        self.goal_head = mlp((feat, *hidden, GOAL_DIM))

    def features(self, obs: PointObs) -> torch.Tensor:
        return torch.cat([self.encoder(point_features(obs)), obs.time_left], dim=-1)

    def forward(self, obs: PointObs) -> torch.Tensor:
        """a = μ_θ(s), (B, 6) in [-1, 1]."""
        return self.action_head(self.features(obs))

    def act_and_goal(self, obs: PointObs) -> tuple[torch.Tensor, torch.Tensor]:
        """(a (B, 6), goal (B, 9)) from one encoder pass."""
        h = self.features(obs)
        return self.action_head(h), self.goal_head(h)


class GraspCritic(nn.Module):
    """Q_φ1, Q_φ2 (twin heads on one encoder that sees s and a) and a goal-auxiliary head."""

    def __init__(self, widths: tuple[int, ...], hidden: tuple[int, ...],
                 fusion: Literal["early", "late"] = "early"):
        super().__init__()
        self.fusion = fusion
        self.encoder = PointNetEncoder(4 + (ACT_DIM if fusion == "early" else 0), widths)
        feat = self.encoder.out_dim + 1 + (ACT_DIM if fusion == "late" else 0)
        self.q_heads = nn.ModuleList(mlp((feat, *hidden, 1)) for _ in range(2))
        self.goal_head = mlp((feat, *hidden, GOAL_DIM))

    def features(self, obs: PointObs, action: torch.Tensor) -> torch.Tensor:
        if self.fusion == "early":
            return torch.cat([self.encoder(point_features(obs, action)), obs.time_left], dim=-1)
        return torch.cat([self.encoder(point_features(obs)), obs.time_left, action], dim=-1)

    def forward(self, obs: PointObs, action: torch.Tensor) -> torch.Tensor:
        """(Q_φ1(s, a), Q_φ2(s, a)) stacked: (2, B)."""
        h = self.features(obs, action)
        return torch.stack([head(h).squeeze(-1) for head in self.q_heads])

    def q_and_goal(self, obs: PointObs, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """((2, B) Q values, (B, 9) goal) from one encoder pass."""
        h = self.features(obs, action)
        return torch.stack([head(h).squeeze(-1) for head in self.q_heads]), self.goal_head(h)
