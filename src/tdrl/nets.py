"""Network building blocks shared by the deep algorithms (their heads live with their math)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

# fp32_precision is "bf16" inside tdrl.utils.matmul_precision("bf16") blocks
_MKLDNN_MATMUL = torch.backends.mkldnn.matmul


def bf16_products() -> bool:
    """Whether float32 matrix products currently run with bfloat16 inputs (oneDNN on CPU)."""
    return _MKLDNN_MATMUL.fp32_precision == "bf16"


def linear(x: torch.Tensor, layer: nn.Linear) -> torch.Tensor:
    """`layer(x)`, with the bias added in place after the product where that is faster.

    Under bf16 products, oneDNN's addmm with its fused bias is slower than mm plus an in-place
    add (`benchmarks/offpolicy_vs_sb3.py --profile`: "bf16" vs "bf16, fused bias"); in float32,
    MKL's fused bias is the faster. Same values either way (the product is accumulated in
    float32 before the bias is added).
    """
    if x.dim() == 2 and layer.bias is not None and bf16_products():
        return torch.mm(x, layer.weight.t()).add_(layer.bias)
    return F.linear(x, layer.weight, layer.bias)


def batched_linear(h: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """b + h @ w for stacked weights w: (n, fan_in, fan_out), b: (n, 1, fan_out), h: (n, B, fan_in);
    as bmm + in-place add under bf16 products, for the reason given in `linear`."""
    if bf16_products():
        return torch.bmm(h, w).add_(b)
    return torch.baddbmm(b, h, w)


class MLP(nn.Sequential):
    """nn.Sequential of Linear and activation layers (same parameters and state_dict keys) whose
    Linear layers run through `linear`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for module in self:
            x = linear(x, module) if isinstance(module, nn.Linear) else module(x)
        return x


def mlp(sizes: Sequence[int], activation: type[nn.Module] = nn.ReLU,
        output_activation: type[nn.Module] | None = None) -> MLP:
    """Linear layers `sizes[0] -> ... -> sizes[-1]` with `activation` between them."""
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(fan_in, fan_out))
        last = i == len(sizes) - 2
        if not last:
            layers.append(activation())
        elif output_activation is not None:
            layers.append(output_activation())
    return MLP(*layers)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@torch.no_grad()
def polyak_update(target: nn.Module, online: nn.Module, rho: float) -> None:
    """φ_targ ← ρ φ_targ + (1 − ρ) φ, in place (lerp_ toward φ by 1 − ρ), one fused call."""
    target_params = list(target.parameters())
    torch._foreach_lerp_(target_params, list(online.parameters()), 1.0 - rho)
