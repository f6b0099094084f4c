"""--precision: bf16 matrix products inside the updates only, float32 everywhere else."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import tdrl
from tdrl.algos import sac
from tdrl.errors import ConfigError, UserError
from tdrl.utils import flush_denormals, matmul_precision, resolve_precision

needs_bf16 = pytest.mark.skipif(not hasattr(torch.backends.mkldnn, "matmul"),
                                reason="this torch has no oneDNN bf16 matmul mode")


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


def test_unknown_precision_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="precision must be one of auto, fp32, bf16"):
        sac.Config(precision="fp16")


def test_flush_denormals_flushes_inside_only() -> None:
    tiny = torch.tensor([1e-40], dtype=torch.float32)
    with flush_denormals():
        assert (tiny * 1.0).item() == 0.0
    assert (tiny * 1.0).item() > 0.0


@needs_bf16
@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_sac_learns_in_either_precision(precision: str, tmp_path: Path) -> None:
    from test_offpolicy_train import ENV_ID, FAST  # registers the tiny env

    result = tdrl.train("sac", ENV_ID, run_dir=tmp_path / "run", progress=False, verbose=False,
                        total_steps=1_200, seed=1, precision=precision, **FAST)
    assert result.summary["precision"] == precision
    assert result.summary["eval_return_mean"] > -1.0, result.summary
