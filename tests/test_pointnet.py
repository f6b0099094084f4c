"""PointNet's fused last layer + max-pool equals the plain per-point MLP followed by a max."""

import torch

from tdrl.pointnet import LinearMaxPool, PointNetEncoder


def reference(encoder: PointNetEncoder, feats: torch.Tensor) -> torch.Tensor:
    """The textbook form: every layer (ReLU included) on every point, then the max over points."""
    h = feats
    for module in encoder.point_mlp:
        h = module(h)
    return h.max(dim=1).values


def test_encoder_values_and_gradients_match_the_plain_mlp_and_max() -> None:
    torch.manual_seed(0)
    encoder = PointNetEncoder(4, (16, 32, 24)).double()
    feats = torch.randn(5, 40, 4, dtype=torch.float64)
    outs, grads = [], []
    for fn in (reference, lambda e, x: e(x)):
        x = feats.clone().requires_grad_(True)
        out = fn(encoder, x)
        # a loss that weighs channels differently and leaves some outputs at exactly 0 (ReLU)
        (out * torch.linspace(-1.0, 2.0, out.shape[1], dtype=torch.float64)).sum().backward()
        outs.append(out.detach())
        grads.append([x.grad] + [p.grad.clone() for p in encoder.parameters()])
        encoder.zero_grad(set_to_none=True)
    assert (outs[0] == 0).any() and (outs[0] > 0).any()
    torch.testing.assert_close(outs[1], outs[0], rtol=0, atol=1e-12)
    for got, want in zip(grads[1], grads[0], strict=True):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


def test_linear_max_pool_passes_gradcheck() -> None:
    torch.manual_seed(1)
    h = torch.randn(3, 7, 5, dtype=torch.float64, requires_grad=True)
    w = torch.randn(4, 5, dtype=torch.float64, requires_grad=True)
    b = torch.randn(4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(LinearMaxPool.apply, (h, w, b))


def test_encoder_without_grad_and_single_layer() -> None:
    torch.manual_seed(2)
    encoder = PointNetEncoder(4, (8,))
    feats = torch.randn(2, 10, 4)
    with torch.no_grad():
        torch.testing.assert_close(encoder(feats), reference(encoder, feats))


def test_encoder_without_grad_equals_the_fused_path() -> None:
    torch.manual_seed(3)
    encoder = PointNetEncoder(4, (8, 16))
    feats = torch.randn(3, 20, 4)
    with_grad = encoder(feats)
    assert with_grad.requires_grad
    with torch.no_grad():
        torch.testing.assert_close(encoder(feats), with_grad.detach(), rtol=0, atol=0)
    frozen = PointNetEncoder(4, (8, 16)).requires_grad_(False)
    frozen.load_state_dict(encoder.state_dict())
    torch.testing.assert_close(frozen(feats), with_grad.detach(), rtol=0, atol=0)
