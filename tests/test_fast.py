"""tdrl.fast.descend is `zero_grad(); backward(); step()` to the bit, checkpoints included."""

from __future__ import annotations

import torch
from torch import nn

from tdrl.fast import adam, descend


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(5, 16), nn.ReLU(), nn.Linear(16, 1))


def test_descend_equals_backward_and_step_for_many_steps() -> None:
    lean, plain = _net(), _net()
    opt_lean, opt_plain = adam(lean.parameters(), 1e-2), adam(plain.parameters(), 1e-2)
    g = torch.Generator().manual_seed(1)
    for _ in range(25):
        x = torch.randn(32, 5, generator=g)
        descend(opt_lean, lean(x).square().mean())
        opt_plain.zero_grad(set_to_none=True)
        plain(x).square().mean().backward()
        opt_plain.step()
    for p, q in zip(lean.parameters(), plain.parameters(), strict=True):
        assert torch.equal(p, q)
        assert p.grad is None  # nothing left behind to zero
    s_lean, s_plain = opt_lean.state_dict(), opt_plain.state_dict()
    for k in s_plain["state"]:
        for field in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(s_lean["state"][k][field], s_plain["state"][k][field])


def test_descend_applies_a_transposed_gradient_in_place() -> None:
    """A weight read through a transposed view (as `nets.StackedLinear` reads its weight) gets a
    gradient with transposed strides from `torch.autograd.grad`; torch's CPU fused Adam kernel
    walks a gradient in its parameter's layout. `descend` must still step as backward() does."""
    torch.manual_seed(0)
    w_lean = nn.Parameter(torch.randn(2, 4, 6))  # (seeds, out, in)
    w_plain = nn.Parameter(w_lean.detach().clone())
    opt_lean, opt_plain = adam([w_lean], 1e-2), adam([w_plain], 1e-2)
    g = torch.Generator().manual_seed(1)
    x0 = torch.randn(2, 8, 6, generator=g)
    assert not torch.autograd.grad(torch.bmm(x0, w_lean.transpose(1, 2)).sum(), [w_lean])[0].is_contiguous()
    for _ in range(5):  # step 1 creates Adam's state (optimizer.step), later ones the fused path
        x, y = torch.randn(2, 8, 6, generator=g), torch.randn(2, 8, 4, generator=g)
        descend(opt_lean, (torch.bmm(x, w_lean.transpose(1, 2)) - y).square().sum())
        opt_plain.zero_grad(set_to_none=True)
        (torch.bmm(x, w_plain.transpose(1, 2)) - y).square().sum().backward()
        opt_plain.step()
        torch.testing.assert_close(w_lean, w_plain, atol=1e-6, rtol=0)


def test_descend_touches_only_its_optimisers_parameters() -> None:
    first, second = nn.Linear(3, 3), nn.Linear(3, 1)
    before = [p.clone() for p in second.parameters()]
    opt = adam(first.parameters(), 1e-2)
    for _ in range(3):
        descend(opt, second(first(torch.randn(8, 3))).sum())
    assert all(torch.equal(a, b) for a, b in zip(before, second.parameters(), strict=True))
    assert all(p.grad is None for p in second.parameters())


def test_clip_grad_norm_matches_torch() -> None:
    from tdrl.fast import clip_grad_norm

    grads = [torch.randn(4, 3) * 5, torch.randn(3) * 5]
    ref = [g.clone() for g in grads]
    params = [torch.zeros_like(g, requires_grad=True) for g in ref]
    for p, g in zip(params, ref, strict=True):
        p.grad = g
    ref_norm = torch.nn.utils.clip_grad_norm_(params, 1.0)
    norm = clip_grad_norm(grads, 1.0)
    assert torch.allclose(norm, ref_norm)
    for g, p in zip(grads, params, strict=True):
        assert torch.allclose(g, p.grad)


def test_every_fast_path_equals_its_public_api_fallback(monkeypatch) -> None:
    """With the private torch entry points switched off (as on a torch build without them),
    the same calls give the same numbers, bit for bit."""
    import tdrl.fast as fast

    g = torch.Generator().manual_seed(0)
    a = [torch.randn(5, 3, generator=g), torch.randn(7, generator=g)]
    b = [torch.randn(5, 3, generator=g), torch.randn(7, generator=g)]

    def run_all() -> list[torch.Tensor]:
        t, s = [x.clone() for x in a], [x.clone() for x in b]
        fast.lerp_(t, s, 0.3)
        c = [x.clone() for x in a]
        fast.copy_(c, s)
        grads = [x.clone() for x in b]
        norm = fast.clip_grad_norm(grads, 0.5)
        net = _net()
        opt = fast.adam(net.parameters(), 1e-2)
        x = torch.randn(16, 5, generator=torch.Generator().manual_seed(1))
        for _ in range(3):
            fast.descend(opt, net(x).square().mean())
        return [*t, *c, *grads, norm, *net.parameters()]

    with_fast = run_all()
    monkeypatch.setattr(fast, "AVAILABLE", {k: False for k in fast.AVAILABLE})
    assert not fast.use_fast("_fused_adam_")
    without = run_all()
    for p, q in zip(with_fast, without, strict=True):
        assert torch.equal(p, q)
