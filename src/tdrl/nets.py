"""Network building blocks shared by the deep algorithms (their heads live with their math)."""

from __future__ import annotations

import copy
import itertools
import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from tdrl import fast
from tdrl.encoders import DictEncoder
from tdrl.envs.dict_obs import ObsKey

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


def polyak_update(target: nn.Module, online: nn.Module, rho: float) -> None:
    """φ_targ ← ρ φ_targ + (1 − ρ) φ, in place (lerp_ toward φ by 1 − ρ), one fused call."""
    fast.lerp_(list(target.parameters()), list(online.parameters()), 1.0 - rho)


def hard_update(target: nn.Module, online: nn.Module) -> None:
    """φ_targ ← φ, in place."""
    fast.copy_(list(target.parameters()), list(online.parameters()))


def frozen_copy(module: nn.Module) -> nn.Module:
    """A target network: same weights (φ_targ ← φ), never touched by an optimiser."""
    return copy.deepcopy(module).requires_grad_(False)


def relu_inplace() -> nn.Module:
    """ReLU that overwrites the preceding Linear's output (its backward does not need it)."""
    return nn.ReLU(inplace=True)


def deterministic_actor(obs_dim: int, act_dim: int, hidden: tuple[int, ...],
                        keys: tuple[ObsKey, ...] = ()) -> nn.Sequential:
    """μ_θ(s) ∈ [-1, 1]^|A| (tanh output, rescaled to the env's bounds outside); for a packed
    Dict observation with image keys (`keys`), a CNN per image key first (`DictEncoder`)."""
    encoder = dict_encoder(keys)
    if encoder is not None:
        return nn.Sequential(encoder, mlp([encoder.out_dim, *hidden, act_dim], relu_inplace,
                                          nn.Tanh))  # type: ignore[arg-type]
    return mlp([obs_dim, *hidden, act_dim], relu_inplace, nn.Tanh)  # type: ignore[arg-type]


def dict_encoder(keys: tuple[ObsKey, ...]) -> DictEncoder | None:
    """A `DictEncoder` when a packed Dict observation has image keys; None: use the vector."""
    return DictEncoder(keys) if any(key.kind == "image" for key in keys) else None


class QEnsemble(nn.Module):
    """n independent Q-networks Q_φ1..Q_φn as one module with stacked weights.

    Layer k holds W_k: (n, fan_in, fan_out), so one batched product evaluates every member on the
    same (s, a) batch: TD3's and SAC's twin critics cost one call per layer instead of two
    networks' worth of Python and kernel launches, and one optimiser over a handful of tensors
    updates both (their losses are summed; the members share no parameters, so each gets its own
    gradient). Members are initialised like independent `nn.Linear`s: U(−1/√fan_in, 1/√fan_in).
    """

    def __init__(self, n: int, obs_dim: int, act_dim: int, hidden: tuple[int, ...],
                 keys: tuple[ObsKey, ...] = ()):
        super().__init__()
        # image keys of a packed Dict observation: each member reads s through its own CNNs
        encoders = [dict_encoder(keys) for _ in range(n)]
        self.encoders = nn.ModuleList(e for e in encoders if e is not None)
        in_dim = self.encoders[0].out_dim if len(self.encoders) else obs_dim
        sizes = [in_dim + act_dim, *hidden, 1]
        self.n = n
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            bound = 1.0 / math.sqrt(fan_in)
            w = torch.empty(n, fan_in, fan_out).uniform_(-bound, bound)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.empty(n, 1, fan_out).uniform_(-bound, bound)))

    def forward(self, obs: torch.Tensor, act: torch.Tensor,
                member: int | None = None) -> torch.Tensor:
        """Q_φi(s, a) for every member i (or only `member`): (n, B), or (1, B)."""
        weights, biases = list(self.weights), list(self.biases)
        if member is not None:  # TD3's actor only needs Q_φ1: skip the other members' FLOPs
            weights = [w[member:member + 1] for w in weights]
            biases = [b[member:member + 1] for b in biases]
        if len(self.encoders):  # (n, B, features + |A|): every member's own view of s
            members = [self.encoders[member]] if member is not None else list(self.encoders)
            feats = torch.stack([encoder(obs) for encoder in members])
            h = torch.cat([feats, act.expand(len(members), *act.shape)], dim=-1)
        else:
            x = torch.cat([obs, act], dim=-1)  # (B, |S| + |A|)
            h = x.expand(weights[0].shape[0], *x.shape)  # (n, B, d), a view: no copy
        last = len(weights) - 1
        for k, (w, b) in enumerate(zip(weights, biases, strict=True)):
            h = batched_linear(h, w, b)  # (n, B, fan_out) = b + h @ W_k
            if k < last:
                # in place is safe (neither the product's nor the bias add's backward reads its
                # output) and saves an allocation plus a pass over (n, B, width) memory
                h = h.relu_()
        return h.squeeze(-1)  # (n, B)


# ---- many seeds at once (tdrl.loops.multiseed) --------------------------------------------


class StackedNets(NamedTuple):
    """K seeds' networks with stacked parameters, as an algorithm builds its agent from them:
    the actor, the critic ensemble, SAC's log α (K,) (None for TD3) and the ξ / ε source."""

    actor: nn.Module
    critic: nn.Module
    log_alpha: torch.Tensor | None
    randn_like: Callable[[torch.Tensor], torch.Tensor]


class StackedLinear(nn.Module):
    """K `nn.Linear`s of one shape, one per seed, as one layer: `weight` (K, out, in) and `bias`
    (K, out), the layers' own names and layouts with a leading seed dimension (so seed k's
    state dict is the stacked one indexed by k). (K, B, in) → (K, B, out): one batched product
    for all seeds, the reason to stack them."""

    def __init__(self, layers: Sequence[nn.Linear]):
        super().__init__()
        self.weight = nn.Parameter(torch.stack([lin.weight.detach() for lin in layers]))
        self.bias = nn.Parameter(torch.stack([lin.bias.detach() for lin in layers]))

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        # the transposed view costs no copy: the batched product reads it as it is
        return batched_linear(h, self.weight.transpose(1, 2), self.bias.unsqueeze(1))


class StackedMLP(nn.Sequential):
    """K MLPs of one architecture (`mlp`), one per seed: each Linear a `StackedLinear` at the same
    index, each activation as it was (they are elementwise). (K, B, in) → (K, B, out)."""

    def __init__(self, mlps: Sequence[nn.Sequential]):
        super().__init__(*[StackedLinear([m[i] for m in mlps]) if isinstance(layer, nn.Linear)  # type: ignore[misc]
                           else copy.deepcopy(layer) for i, layer in enumerate(mlps[0])])


class StackedQEnsemble(nn.Module):
    """K seeds' `QEnsemble`s as one module: `weights.k` (K, n, fan_in, fan_out), `biases.k`
    (K, n, 1, fan_out), QEnsemble's names with a leading seed dimension. All K·n members run
    in one batched product per layer, each on its own seed's batch."""

    def __init__(self, ensembles: Sequence[QEnsemble]):
        super().__init__()
        self.n = ensembles[0].n
        self.weights = nn.ParameterList(
            [nn.Parameter(torch.stack([e.weights[i].detach() for e in ensembles]))
             for i in range(len(ensembles[0].weights))])
        self.biases = nn.ParameterList(
            [nn.Parameter(torch.stack([e.biases[i].detach() for e in ensembles]))
             for i in range(len(ensembles[0].biases))])

    def forward(self, obs: torch.Tensor, act: torch.Tensor,
                member: int | None = None) -> torch.Tensor:
        """Q_φi(s, a) of every seed and member: obs (K, B, |S|), act (K, B, |A|) → (K, n, B), or
        (K, 1, B) for one `member`."""
        x = torch.cat([obs, act], dim=-1)  # (K, B, d)
        weights, biases = list(self.weights), list(self.biases)
        if member is not None:  # TD3's actor only needs Q_φ1
            weights = [w[:, member:member + 1] for w in weights]
            biases = [b[:, member:member + 1] for b in biases]
        k, n, batch = x.shape[0], weights[0].shape[1], x.shape[1]
        # (K·n, B, d): member i of seed k sees seed k's batch
        h = x.unsqueeze(1).expand(k, n, *x.shape[1:]).reshape(k * n, *x.shape[1:])
        last = len(weights) - 1
        for j, (w, b) in enumerate(zip(weights, biases, strict=True)):
            h = batched_linear(h, w.reshape(k * n, *w.shape[2:]), b.reshape(k * n, *b.shape[2:]))
            if j < last:
                h = h.relu_()  # in place, as in QEnsemble
        return h.view(k, n, batch)
