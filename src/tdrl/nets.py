"""Network building blocks shared by the deep algorithms (their heads live with their math)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import nn


def mlp(sizes: Sequence[int], activation: type[nn.Module] = nn.ReLU,
        output_activation: type[nn.Module] | None = None) -> nn.Sequential:
    """Linear layers `sizes[0] -> ... -> sizes[-1]` with `activation` between them."""
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(fan_in, fan_out))
        last = i == len(sizes) - 2
        if not last:
            layers.append(activation())
        elif output_activation is not None:
            layers.append(output_activation())
    return nn.Sequential(*layers)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@torch.no_grad()
def polyak_update(target: nn.Module, online: nn.Module, rho: float) -> None:
    """φ_targ ← ρ φ_targ + (1 − ρ) φ, in place (lerp_ toward φ by 1 − ρ), one fused call."""
    target_params = list(target.parameters())
    torch._foreach_lerp_(target_params, list(online.parameters()), 1.0 - rho)
