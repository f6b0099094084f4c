"""Fast paths, in one place: every private or version-dependent torch call tdrl makes lives here,
behind a check that it exists and a public-API fallback that computes the same numbers.

Why these exist. On a CPU, one update of a 256×256 MLP takes a few milliseconds, and the Python
around the arithmetic (`Optimizer.step()`'s hooks, profiler range and per-parameter state
lookups, `zero_grad`, one kernel launch per tensor) costs about as much as the fused kernels
themselves. So:

- `descend` / `apply_gradients` compute gradients with `torch.autograd.grad` (nothing is written
  to `.grad`, nothing to zero) and, once the optimiser's state exists, run torch's fused Adam
  kernel on that very state, as `step()` would without its regrouping of the tensors: the same
  arithmetic, and `optimizer.state_dict()` (checkpoints) stays what it would have been.
- `lerp_`, `copy_`, `grad_norm` and `scale_` are one fused `torch._foreach_*` call over a list
  of tensors, or a Python loop over the public per-tensor ops where those are missing.
- `FlatParameters` gives an optimiser one flat tensor instead of many small ones.
- `maybe_compile` wraps `torch.compile` when a config asks for it.
- `keep_heap_memory` keeps large freed blocks in glibc's heap (many seeds' stacked tensors).

`AVAILABLE` says which private entry points this torch build has; tests/test_fast.py checks
that each fast path equals its fallback bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

Tensor = torch.Tensor

AVAILABLE: dict[str, bool] = {
    name: hasattr(torch, name)
    for name in ("_fused_adam_", "_foreach_add_", "_foreach_lerp_", "_foreach_copy_",
                 "_foreach_norm", "_foreach_mul_")
}


def use_fast(*names: str) -> bool:
    return all(AVAILABLE.get(n, False) for n in names)


# ---- list-of-tensor ops -------------------------------------------------------------------


@torch.no_grad()
def lerp_(targets: Sequence[Tensor], sources: Sequence[Tensor], weight: float) -> None:
    """t ← t + weight (s − t) for every pair (Polyak averaging), in place."""
    if use_fast("_foreach_lerp_"):
        torch._foreach_lerp_(list(targets), list(sources), weight)
        return
    for t, s in zip(targets, sources, strict=True):
        t.lerp_(s, weight)


@torch.no_grad()
def copy_(targets: Sequence[Tensor], sources: Sequence[Tensor]) -> None:
    """t ← s for every pair, in place (a hard target-network copy)."""
    if use_fast("_foreach_copy_"):
        torch._foreach_copy_(list(targets), list(sources))
        return
    for t, s in zip(targets, sources, strict=True):
        t.copy_(s)


def grad_norm(grads: Sequence[Tensor]) -> Tensor:
    """‖g‖₂ over all tensors together (no host sync)."""
    norms = torch._foreach_norm(list(grads)) if use_fast("_foreach_norm") else \
        [torch.linalg.vector_norm(g) for g in grads]
    return torch.linalg.vector_norm(torch.stack(list(norms)))


def scale_(tensors: Sequence[Tensor], factor: Tensor) -> None:
    """t ← factor · t for every tensor, in place."""
    if use_fast("_foreach_mul_"):
        torch._foreach_mul_(list(tensors), factor)
        return
    for t in tensors:
        t.mul_(factor)


def clip_grad_norm(grads: Sequence[Tensor], max_norm: float) -> Tensor:
    """Scale g in place so that ‖g‖₂ ≤ max_norm; returns ‖g‖₂ before clipping (torch's
    `clip_grad_norm_` on a list of gradients, without its per-call regrouping)."""
    total = grad_norm(grads)
    scale_(grads, (max_norm / (total + 1e-6)).clamp_(max=1.0))
    return total


# ---- optimiser steps ----------------------------------------------------------------------


def adam(params: object, lr: float, eps: float = 1e-8) -> torch.optim.Adam:
    """Adam with the fused kernel where this torch build has it for the device, else foreach."""
    params = list(params)  # type: ignore[call-overload]  # a generator would be spent by the first try
    try:
        return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)  # type: ignore[arg-type]
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, eps=eps, foreach=True)  # type: ignore[arg-type]


def _lean(optimizer: torch.optim.Optimizer) -> bool:
    """Whether `optimizer` is a plain fused Adam, with float lr, over tensors of one device and
    dtype: what one `torch._fused_adam_` call reproduces exactly."""
    if not use_fast("_fused_adam_", "_foreach_add_"):
        return False
    if not isinstance(optimizer, torch.optim.Adam) or len(optimizer.param_groups) != 1:
        return False
    group = optimizer.param_groups[0]
    return bool(group.get("fused")) and not group["amsgrad"] and \
        not group.get("decoupled_weight_decay", False) and not group["differentiable"] and \
        not isinstance(group["lr"], torch.Tensor) and \
        len({(p.device, p.dtype) for p in group["params"]}) == 1


def fused_adam_step(optimizer: torch.optim.Optimizer, grads: list[Tensor]) -> bool:
    """`optimizer.step()` with gradients `grads` (one per parameter of its single group), run as
    torch's fused Adam kernel on the optimiser's own state; False (nothing done) where that
    would not be exactly `step()`: another optimiser, AMSGrad, mixed devices, no state yet
    (first step), or a torch build without the kernel."""
    if not _lean(optimizer):
        return False
    group = optimizer.param_groups[0]
    params: list[Tensor] = group["params"]
    state = optimizer.state
    if not all(p in state for p in params):
        return False
    moments = [state[p] for p in params]
    steps = [m["step"] for m in moments]
    # what step() runs for tensors of one device and dtype, minus its per-call regrouping
    torch._foreach_add_(steps, 1)
    torch._fused_adam_(params, grads, [m["exp_avg"] for m in moments],
                       [m["exp_avg_sq"] for m in moments], [], steps, amsgrad=False,
                       lr=group["lr"], beta1=group["betas"][0], beta2=group["betas"][1],
                       weight_decay=group["weight_decay"], eps=group["eps"],
                       maximize=group["maximize"], grad_scale=None, found_inf=None)
    return True


def apply_gradients(optimizer: torch.optim.Optimizer, grads: list[Tensor]) -> None:
    """`optimizer.step()` with `grads` as the gradients of its (single group of) parameters."""
    params = optimizer.param_groups[0]["params"]
    # torch 2.13's CPU fused Adam walks a gradient's memory in its parameter's layout, ignoring
    # its strides: a transposed gradient, as `torch.autograd.grad` returns for a parameter used
    # through a transposed view (`nets.StackedLinear`), would be applied transposed. backward()
    # gives .grad its parameter's layout; gradients handed in here get no such promise.
    grads = [g if g.stride() == p.stride() else torch.empty_like(p).copy_(g)
             for p, g in zip(params, grads, strict=True)]
    if fused_adam_step(optimizer, grads):
        return
    for p, g in zip(params, grads, strict=True):
        p.grad = g
    optimizer.step()
    for p in params:
        p.grad = None


def descend(optimizer: torch.optim.Optimizer, loss: Tensor) -> None:
    """One gradient step on `loss` for the optimiser's parameters, and only for them."""
    params = optimizer.param_groups[0]["params"]
    apply_gradients(optimizer, list(torch.autograd.grad(loss, params)))


def step(optimizer: torch.optim.Optimizer) -> None:
    """`optimizer.step()` on the gradients in `.grad`, through `fused_adam_step` where it applies:
    torch.optim's step wrapper costs ~90 µs a call on a 2 GHz Xeon, almost as much as the fused
    kernel's update of all 140k parameters of two 256×256 MLPs."""
    grads = [p.grad for p in optimizer.param_groups[0]["params"]]
    if any(g is None for g in grads) or not fused_adam_step(optimizer, grads):  # type: ignore[arg-type]
        optimizer.step()


class FlatParameters:
    """The parameters of some modules as views into one buffer, their gradients into another.

    Same parameters, same optimiser maths, fewer kernels: with ~14 small tensors per update the
    per-tensor loops of Adam, gradient clipping and zero_grad cost more than the arithmetic, so
    the optimiser is given the one flat tensor `param` instead. The modules keep their own
    nn.Parameters (state dicts unchanged); their `.data` and `.grad` are views into the buffers
    (backward accumulates into an existing .grad in place), so `zero_grad` here must be used,
    never one that sets the module gradients to None.
    """

    def __init__(self, modules: list[nn.Module]):
        self.params = params = [p for m in modules for p in m.parameters()]
        n = sum(p.numel() for p in params)
        self.param = nn.Parameter(torch.empty(n))  # the optimiser's view of all of them
        self.param.grad = torch.zeros(n)
        offset = 0
        with torch.no_grad():
            for p in params:
                k = p.numel()
                self.param[offset:offset + k].copy_(p.flatten())
                p.data = self.param.data[offset:offset + k].view_as(p)
                p.grad = self.param.grad[offset:offset + k].view_as(p)
                offset += k

    def optimizer_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """An optimiser state dict over the separate tensors as one over `param`: each
        per-tensor buffer concatenated in parameter order."""
        groups = state["param_groups"]
        if len(groups) != 1 or len(groups[0]["params"]) == 1:
            return state  # already flat (or not ours to convert: load_state_dict will say so)
        per_tensor = state["state"]
        first = next(iter(per_tensor.values()), None)
        if first is None:
            return {"state": {}, "param_groups": [{**groups[0], "params": [0]}]}
        flat: dict[str, Any] = {"step": first["step"]}
        for key in ("exp_avg", "exp_avg_sq"):
            flat[key] = torch.cat([per_tensor[i][key].flatten() if i in per_tensor
                                   else torch.zeros(p.numel())
                                   for i, p in zip(groups[0]["params"], self.params, strict=True)])
        return {"state": {0: flat}, "param_groups": [{**groups[0], "params": [0]}]}

    def zero_grad(self) -> None:
        assert self.param.grad is not None
        self.param.grad.zero_()

    def clip_grad_norm(self, max_norm: float) -> Tensor:
        """g ← g · min(1, max_norm / ‖g‖) over all parameters at once; returns ‖g‖ (no sync)."""
        grad = self.param.grad
        assert grad is not None
        norm = torch.linalg.vector_norm(grad)
        grad.mul_(torch.clamp(max_norm / (norm + 1e-6), max=1.0))
        return norm


# ---- memory --------------------------------------------------------------------------------

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def keep_heap_memory() -> bool:
    """Ask glibc's malloc to serve blocks up to 32 MB from its heap and to keep freed memory
    instead of mapping fresh pages from the OS for every large tensor and unmapping them when it
    is freed. Many seeds' stacked activations are several MB each (K seeds × 2 critics × batch
    256 × 256 floats), and fresh pages cost a page fault per 4 KB at their first write: about
    a fifth of a K = 8 SAC update on one core. Process-wide, changes no number, and the memory
    stays with the process for its next tensors; False (nothing done) where the C library has
    no mallopt (not glibc)."""
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, 32 << 20)) and bool(mallopt(_M_TRIM_THRESHOLD, 1 << 30))


# ---- compiled functions --------------------------------------------------------------------


def maybe_compile(fn: Callable, enabled: bool) -> Callable:
    """`torch.compile(fn)` when the config asks for it (first calls pay the compile time)."""
    if not enabled:
        return fn
    if not hasattr(torch, "compile"):
        return fn
    return torch.compile(fn, dynamic=False)


# ---- inference without nn.Module dispatch --------------------------------------------------


def inference_forward(net: nn.Module) -> Callable[[Tensor], Tensor]:
    """The function `net` computes, as plain addmm / activation calls on its live parameters.

    For the per-env-step forward under no_grad: at batch 1 the nn.Module call machinery (six
    `_call_impl`s for a 2-hidden-layer MLP) costs more than the matrix products. Anything but
    an `mlp()`-style stack of Linear and ReLU/Tanh layers falls back to `net` itself.
    """
    activations: dict[type[nn.Module], Callable[[Tensor], Tensor]] = {
        nn.ReLU: torch.relu_, nn.Tanh: torch.tanh_}
    layers: list[list[Any]] = []  # [Wᵀ (view, tracks optimiser steps), b, activation | None]
    for m in net if isinstance(net, nn.Sequential) else [net]:
        if isinstance(m, nn.Linear) and m.bias is not None:
            layers.append([m.weight.t(), m.bias, None])
        elif type(m) in activations and layers and layers[-1][2] is None:
            layers[-1][2] = activations[type(m)]
        else:
            return net

    def forward(x: Tensor) -> Tensor:
        for w_t, b, act in layers:
            x = torch.addmm(b, x, w_t)
            if act is not None:
                x = act(x)
        return x

    return forward


# ---- DQN's MLP Q-network without autograd --------------------------------------------------


def mlp_loss_and_grads(layers: list[nn.Linear], obs: Tensor, act: Tensor, y: Tensor,
                       weights: Tensor | None, kind: str,
                       loss_fn: Callable[[Tensor, Tensor, Tensor | None, str], Tensor]
                       ) -> tuple[Tensor, Tensor, list[Tensor]]:
    """(L(φ), Q_φ(s_i, a_i), ∇_φ L) for a ReLU MLP Q-network, backpropagation written out.

    Forward h_0 = s, h_k = relu(W_k h_{k−1} + b_k), Q = W_L h_{L−1} + b_L. With δ_L = ∂L/∂Q,
    which is nonzero only in column a_i, where it is w_i ℓ'(Q_φ(s_i, a_i) − y_i) / N:
        ∂L/∂W_k = δ_kᵀ h_{k−1},   ∂L/∂b_k = Σ_i δ_k,i,   δ_{k−1} = δ_k W_k ⊙ [h_{k−1} > 0].
    The same numbers as autograd (tests/test_dqn_math.py), in ~2/3 of the time: at batch 64
    autograd's graph bookkeeping costs about as much as the matrix products themselves.

    K seeds' networks stacked (`layers` with weight (K, out, in) and bias (K, out), obs
    (K, B, |S|), act (K, B, 1), y (K, B)) run the same steps as batched products; the loss is
    then one per seed and each weight's gradient comes out in its parameter's own layout.
    """
    stacked = obs.dim() == 3
    with torch.no_grad():
        h = [obs.float()]  # h_0 .. h_{L−1}, then Q
        for k, layer in enumerate(layers):
            if stacked:
                z = torch.baddbmm(layer.bias.unsqueeze(1), h[-1], layer.weight.transpose(1, 2))
            else:
                z = torch.addmm(layer.bias, h[-1], layer.weight.t())
            h.append(z.relu_() if k < len(layers) - 1 else z)
        q = h.pop()  # (..., B, A)
        q_sa = q.gather(-1, act).squeeze(-1)  # (..., B)
        loss = loss_fn(q_sa, y, weights, kind)
        td = q_sa - y
        dl = td.clamp(-1.0, 1.0) if kind == "huber" else 2.0 * td  # ℓ'(δ): Huber's is clipped
        if weights is not None:
            dl = dl * weights
        delta = torch.zeros_like(q).scatter_(-1, act, (dl / td.shape[-1]).unsqueeze(-1))
        grads: list[Tensor] = []
        for k in range(len(layers) - 1, -1, -1):
            if stacked:
                grads[:0] = [torch.bmm(delta.transpose(1, 2), h[k]), delta.sum(1)]
            else:
                grads[:0] = [delta.t().mm(h[k]), delta.sum(0)]
            if k > 0:  # relu' = [h > 0]
                delta = (torch.bmm(delta, layers[k].weight) if stacked
                         else delta.mm(layers[k].weight)).masked_fill_(h[k] <= 0, 0.0)
    return loss, q_sa, grads


def numpy_greedy(layers: list[nn.Linear] | None, device: torch.device
                 ) -> Callable[[np.ndarray], np.ndarray] | None:
    """argmax_a Q_φ(s, a) of a plain ReLU MLP in NumPy, on views of φ's own storage (the
    optimiser updates φ in place, so the views always hold the current φ): ~10 µs per step
    against ~45 µs through torch's dispatcher for the same 3 matrix products. None where that
    does not apply (another network, or not on the CPU)."""
    if device.type != "cpu" or layers is None:
        return None
    ops = [(m.weight.detach().numpy().T, m.bias.detach().numpy()) for m in layers]

    def act(obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)  # (N, obs_dim)
        for k, (w_t, b) in enumerate(ops):
            x = x @ w_t + b
            if k < len(ops) - 1:
                x = np.maximum(x, 0.0)
        return x.argmax(axis=1)

    return act
