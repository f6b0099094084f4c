"""PointNet encoders and GA-DDPG's actor and critic (plain PyTorch, sized for a CPU).

PointNet (Qi et al. 2017) without its transform nets: one MLP shared by every point, then a
symmetric max-pool over the points, so the feature does not depend on the points' order. GA-DDPG
used PointNet++; on this project's CPU one update with it costs ≈ 48× more (GRASPING.md).

Per-point input: (x, y, z, is_gripper), then any extra channels of the observed points (the
env's ``point_age``: steps since the point was seen; 0 for the gripper points). The observed
gripper control points are appended to the object cloud as extra points labelled 1, so the
network sees where its fingers are relative to the object (the public code dropped them). The
critic fuses the action *early*: a is broadcast to every point and concatenated to its input;
`fusion="late"` appends a to the pooled feature instead. The remaining time (T − t)/T is
appended to the pooled feature.

Heads return raw outputs; ga_ddpg.py turns them into poses:
- actor action head: a ∈ [-1, 1]^6 (tanh), the EE-frame delta (translation, rotation vector);
- both goal-auxiliary heads: 9 numbers, a translation (3, metres) and a 6D rotation (two columns
  of R before Gram–Schmidt, Zhou et al. 2019: continuous, unlike quaternions or Euler angles).
"""

from __future__ import annotations

from typing import Any, Literal

import torch
from torch import nn

from tdrl.nets import mlp
from tdrl.replay.grasp import PointObs

ACT_DIM = 6
GOAL_DIM = 9  # translation (3) + 6D rotation (6)
POINT_DIM = 4  # x, y, z, is_gripper: the per-point input before any extra channel


def point_features(obs: PointObs, action: torch.Tensor | None = None) -> torch.Tensor:
    """(B, N [+6], 4 + E [+6]): xyz + is_gripper label + the E extra channels of obs.points
    (E = 0 for (B, N, 3) points) per point, the action broadcast if given."""
    pts = obs.points  # (B, N, 3 + E)
    feats = torch.cat([pts[..., :3], torch.zeros_like(pts[..., :1]), pts[..., 3:]], dim=-1)
    if obs.gripper_points is not None:
        gp = obs.gripper_points  # (B, 6, 3); extra channels 0: the gripper is seen now
        extra = gp.new_zeros((*gp.shape[:-1], pts.shape[-1] - 3))
        feats = torch.cat([feats, torch.cat([gp, torch.ones_like(gp[..., :1]), extra], dim=-1)],
                          dim=1)
    if action is not None:  # early fusion: every point sees the action
        feats = torch.cat([feats, action[:, None, :].expand(-1, feats.shape[1], -1)], dim=-1)
    return feats


class LinearMaxPool(torch.autograd.Function):
    """max_n (h_n Wᵀ + b) over the points n: PointNet's last per-point layer and its max-pool
    as one autograd node, (B, N, C_in) → (B, C_out).

    Only the winning point of each (sample, channel) receives gradient, so the backward gathers
    those B·C_out rows of h instead of materialising the (B, N, C_out) gradient of the layer's
    output (autograd's max backward fills it with zeros, then two products over all B·N points
    and a ReLU mask read it back): the same numbers, several passes over the largest tensor of
    the network fewer (`benchmarks/ga_ddpg_speed.py`).
    """

    @staticmethod
    def forward(ctx: Any, h: torch.Tensor, weight: torch.Tensor,
                bias: torch.Tensor) -> torch.Tensor:
        # max_n (h_n Wᵀ) + b = max_n (h_n Wᵀ + b): the bias is added to the (B, C_out) maxima
        # instead of to all B·N rows
        values, winners = torch.matmul(h, weight.t()).max(dim=1)  # (B, C_out) each
        ctx.save_for_backward(h, weight, winners)
        return values.add_(bias)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        h, weight, winners = ctx.saved_tensors
        index = winners.unsqueeze(-1).expand(-1, -1, h.shape[-1])  # (B, C_out, C_in)
        grad_h = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:  # ∂L/∂h_n = Σ_c [n wins c] g_c W_c
            grad_h = torch.zeros_like(h).scatter_add_(1, index, grad.unsqueeze(-1) * weight)
        if ctx.needs_input_grad[1]:  # ∂L/∂W_c = Σ_b g_bc h_b,winner(b,c)
            grad_w = (grad.unsqueeze(-1) * torch.gather(h, 1, index)).sum(dim=0)
        if ctx.needs_input_grad[2]:
            grad_b = grad.sum(dim=0)
        return grad_h, grad_w, grad_b


def widen_point_input(state: dict[str, torch.Tensor], extra: int) -> dict[str, torch.Tensor]:
    """A GraspActor / GraspCritic state dict whose encoder takes `extra` more per-point channels,
    with the same outputs: the first layer's weight gains `extra` columns of zeros where
    `point_features` puts the new channels (after is_gripper, before an early-fused action),
    so the widened network ignores them until training gives those columns weight."""
    key = "encoder.point_mlp.0.weight"
    w = state[key]  # (C_out, 4 [+6])
    cols = w.new_zeros((w.shape[0], extra))
    return {**state, key: torch.cat([w[:, :POINT_DIM], cols, w[:, POINT_DIM:]], dim=1)}


def extra_point_channels(state: dict[str, torch.Tensor], action_channels: int = 0) -> int:
    """How many extra per-point channels (beyond xyz, is_gripper) a state dict's encoder
    takes; `action_channels` = 6 for an early-fusion critic."""
    return state["encoder.point_mlp.0.weight"].shape[1] - POINT_DIM - action_channels


class PointNetEncoder(nn.Module):
    """Shared per-point MLP (ReLU after every layer) + max-pool: (B, N, C) → (B, widths[-1])."""

    def __init__(self, in_dim: int, widths: tuple[int, ...]):
        super().__init__()
        self.point_mlp = mlp((in_dim, *widths), output_activation=nn.ReLU)
        self.out_dim = widths[-1]

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        *hidden, last, _ = self.point_mlp  # [Linear, ReLU]*, Linear, ReLU
        b, n, _ = feats.shape
        # points as rows of one 2-D batch: each Linear then returns a fresh tensor, so its ReLU
        # can run in place (a Linear's backward does not read its output); on a 3-D input the
        # Linear returns a view, and an in-place op on a view makes autograd copy it twice more
        h = feats.reshape(b * n, -1)
        for module in hidden:
            h = torch.relu_(h) if isinstance(module, nn.ReLU) else module(h)
        h = h.view(b, n, -1)
        # max_n ReLU(z_n) = ReLU(max_n z_n) (ReLU is monotone): pool first, then a (B, C) ReLU
        if torch.is_grad_enabled() and (h.requires_grad or last.weight.requires_grad):
            return torch.relu(LinearMaxPool.apply(h, last.weight, last.bias))
        # no backward to come (targets, acting): amax, several times cheaper than max's indices
        return torch.relu(torch.matmul(h, last.weight.t()).amax(dim=1).add_(last.bias))


class GraspActor(nn.Module):
    """π_θ(s) with its own encoder; an action head and a goal-auxiliary head branch from the
    pooled feature, so the auxiliary loss shapes the encoder but never the action head."""

    def __init__(self, widths: tuple[int, ...], hidden: tuple[int, ...], extra_channels: int = 0):
        super().__init__()
        self.encoder = PointNetEncoder(POINT_DIM + extra_channels, widths)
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
                 fusion: Literal["early", "late"] = "early", extra_channels: int = 0):
        super().__init__()
        self.fusion = fusion
        self.encoder = PointNetEncoder(
            POINT_DIM + extra_channels + (ACT_DIM if fusion == "early" else 0), widths)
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
