"""Gradient steps with less per-call bookkeeping than `loss.backward(); optimizer.step()`.

On a CPU, one update of a 256×256 MLP takes a few milliseconds, and `Optimizer.step()`'s
Python (hooks, profiler range, per-parameter state lookups, `zero_grad`) costs about as much
as the fused Adam kernel itself. `descend` computes the gradients with `torch.autograd.grad`
(nothing is written to `.grad`, so there is nothing to zero) and, once the optimiser's state
exists, runs torch's fused Adam kernel on that very state, as `step()` would (without its
regrouping of the tensors by device and dtype): the same arithmetic, and
`optimizer.state_dict()` (checkpoints) stays what it would have been.
"""

from __future__ import annotations

import torch


def adam(params: object, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel: one call updates every tensor (no per-parameter Python)."""
    return torch.optim.Adam(params, lr=lr, fused=True)  # type: ignore[arg-type]


def _lean(optimizer: torch.optim.Optimizer) -> bool:
    """Whether `optimizer` is a plain fused Adam, with float lr, over tensors of one device and
    dtype: what one `torch._fused_adam_` call reproduces exactly."""
    if not isinstance(optimizer, torch.optim.Adam) or len(optimizer.param_groups) != 1:
        return False
    group = optimizer.param_groups[0]
    return bool(group["fused"]) and not group["amsgrad"] and \
        not group.get("decoupled_weight_decay", False) and not group["differentiable"] and \
        not isinstance(group["lr"], torch.Tensor) and \
        len({(p.device, p.dtype) for p in group["params"]}) == 1


def fused_adam_step(optimizer: torch.optim.Optimizer, grads: list[torch.Tensor]) -> bool:
    """`optimizer.step()` with gradients `grads` (one per parameter of its single group), run as
    torch's fused Adam kernel on the optimiser's own state; False (nothing done) where that
    would not be exactly `step()`: another optimiser, AMSGrad, mixed devices, or no state yet
    (first step)."""
    if not _lean(optimizer):
        return False
    group = optimizer.param_groups[0]
    params: list[torch.Tensor] = group["params"]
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


def apply_gradients(optimizer: torch.optim.Optimizer, grads: list[torch.Tensor]) -> None:
    """`optimizer.step()` with `grads` as the gradients of its (single group of) parameters."""
    if fused_adam_step(optimizer, grads):
        return
    params = optimizer.param_groups[0]["params"]
    for p, g in zip(params, grads, strict=True):
        p.grad = g
    optimizer.step()
    for p in params:
        p.grad = None


def clip_grad_norm(grads: list[torch.Tensor], max_norm: float) -> torch.Tensor:
    """Scale g in place so that ‖g‖₂ ≤ max_norm; returns ‖g‖₂ before clipping (torch's
    `clip_grad_norm_` on a list of gradients, without its per-call regrouping)."""
    total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
    torch._foreach_mul_(grads, (max_norm / (total + 1e-6)).clamp_(max=1.0))
    return total


def descend(optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    """One gradient step on `loss` for the optimiser's parameters, and only for them."""
    params = optimizer.param_groups[0]["params"]
    apply_gradients(optimizer, list(torch.autograd.grad(loss, params)))
