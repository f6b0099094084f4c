"""--precision: bf16 matrix products inside the updates only, float32 everywhere else."""

from __future__ import annotations

import contextlib
from pathlib import Path

import pytest
import torch

import tdrl
from tdrl import utils
from tdrl.algos import sac
from tdrl.errors import ConfigError, UserError
from tdrl.utils import cpu_supports_bf16, flush_denormals, matmul_precision, resolve_precision

needs_bf16 = pytest.mark.skipif(not cpu_supports_bf16(),
                                reason="oneDNN does not multiply in bf16 on this torch and CPU")


@needs_bf16
def test_bf16_block_rounds_products_and_restores_the_setting() -> None:
    g = torch.Generator().manual_seed(0)
    a, w = torch.randn(64, 256, generator=g), torch.randn(256, 64, generator=g)
    exact = (a.double() @ w.double())
    before = torch.backends.mkldnn.matmul.fp32_precision
    with matmul_precision("bf16"):
        low = a @ w
    assert torch.backends.mkldnn.matmul.fp32_precision == before
    fp32 = a @ w
    err_low, err_fp32 = (low.double() - exact).abs().max(), (fp32.double() - exact).abs().max()
    assert low.dtype == torch.float32
    # bf16 inputs: ~2^-9 relative rounding per factor; float32: ~1e-6
    assert err_fp32 < 1e-3 < err_low < 0.02 * exact.abs().max()


@needs_bf16
def test_bf16_applies_to_the_backward_pass_run_inside_the_block() -> None:
    a = torch.randn(32, 256, requires_grad=True)
    w = torch.randn(256, 32, dtype=torch.float64)
    with matmul_precision("bf16"):
        (a @ w.float()).sum().backward()
    exact = w.sum(dim=1).expand(32, -1)
    assert a.grad is not None and a.grad.dtype == torch.float32
    assert (a.grad.double() - exact).abs().max() > 1e-3  # rounded in bf16, not float32


def test_fp32_block_changes_nothing() -> None:
    a, w = torch.randn(8, 16), torch.randn(16, 8)
    with matmul_precision("fp32"):
        inside = a @ w
    assert torch.equal(inside, a @ w)


def test_auto_is_fp32_off_the_cpu_and_bf16_is_refused_there() -> None:
    assert resolve_precision("auto", torch.device("cuda")) == "fp32"
    assert resolve_precision("fp32", torch.device("cpu")) == "fp32"
    with pytest.raises(UserError, match="--precision fp32"):
        resolve_precision("bf16", torch.device("cuda"))


def test_bf16_is_refused_on_a_cpu_without_bf16(monkeypatch) -> None:
    monkeypatch.setattr(utils, "cpu_supports_bf16", lambda: False)
    with pytest.raises(UserError, match="this one does not; use --precision fp32"):
        resolve_precision("bf16", torch.device("cpu"))
    monkeypatch.setattr(utils, "cpu_has_fast_bf16", lambda: False)
    assert resolve_precision("auto", torch.device("cpu")) == "fp32"


def test_bf16_support_is_decided_by_a_product_not_by_the_cpu_flag(monkeypatch) -> None:
    # an AVX-512F Xeon without AVX512-BF16 reports oneDNN bf16 support, yet ignores the mode:
    # its products come out in float32, which a block that changes nothing stands in for here
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True)
    monkeypatch.setattr(utils, "matmul_precision", lambda precision: contextlib.nullcontext())
    utils.cpu_supports_bf16.cache_clear()
    try:
        assert not utils.cpu_supports_bf16()
        assert not utils.cpu_has_fast_bf16()
    finally:
        utils.cpu_supports_bf16.cache_clear()  # the real answer again for the other tests


def test_unknown_precision_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="precision must be one of auto, fp32, bf16"):
        sac.Config(precision="fp16")


def test_flush_denormals_flushes_inside_only() -> None:
    tiny = torch.tensor([1e-40], dtype=torch.float32)
    with flush_denormals():
        assert (tiny * 1.0).item() == 0.0
    assert (tiny * 1.0).item() > 0.0


@pytest.mark.parametrize("precision", ["fp32", pytest.param("bf16", marks=needs_bf16)])
def test_sac_learns_in_either_precision(precision: str, tmp_path: Path) -> None:
    from test_offpolicy_train import ENV_ID, FAST  # registers the tiny env

    result = tdrl.train("sac", ENV_ID, run_dir=tmp_path / "run", progress=False, verbose=False,
                        total_steps=1_200, seed=1, precision=precision, **FAST)
    assert result.summary["precision"] == precision
    assert result.summary["eval_return_mean"] > -1.0, result.summary


@needs_bf16
def test_bias_after_the_product_matches_linear_and_baddbmm_in_bf16() -> None:
    from torch import nn

    from tdrl.nets import batched_linear, linear, mlp

    torch.manual_seed(0)
    layer = nn.Linear(256, 64)
    x = torch.randn(32, 256, requires_grad=True)
    w, b = torch.randn(2, 256, 64, requires_grad=True), torch.randn(2, 1, 64, requires_grad=True)
    h = torch.randn(2, 32, 256)
    with matmul_precision("bf16"):
        ref, ref_b = layer(x), torch.baddbmm(b, h, w)
        out, out_b = linear(x, layer), batched_linear(h, w, b)
        g_ref = torch.autograd.grad(ref.square().sum() + ref_b.square().sum(), [x, w, b, layer.bias])
        g_out = torch.autograd.grad(out.square().sum() + out_b.square().sum(), [x, w, b, layer.bias])
    # both accumulate the bf16-rounded product in float32, then add the bias: equal to rounding
    assert torch.allclose(out, ref, atol=1e-5) and torch.allclose(out_b, ref_b, atol=1e-4)
    for a, c in zip(g_out, g_ref, strict=True):
        assert torch.allclose(a, c, rtol=1e-4, atol=1e-3)
    net = mlp([8, 16, 2])
    assert isinstance(net, nn.Sequential) and list(net.state_dict()) == \
        ["0.weight", "0.bias", "2.weight", "2.bias"]  # checkpoints keep nn.Sequential's keys
