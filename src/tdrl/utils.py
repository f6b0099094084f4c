"""Small helpers shared by every algorithm: seeding, devices, threads."""

from __future__ import annotations

import contextlib
import difflib
import functools
import os
import random
from collections.abc import Iterable, Iterator

import numpy as np
import torch

from tdrl.errors import UserError


def linear_schedule(start: float, end: float, duration: float, step: int) -> float:
    """Linear from `start` to `end` over `duration` steps, then flat (ε, α, PER's β)."""
    return start + (end - start) * min(step / max(duration, 1.0), 1.0)


def seed_everything(seed: int) -> np.random.Generator:
    """Seed Python, NumPy and PyTorch; return the NumPy generator the algorithm should use."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def resolve_device(device: str) -> torch.device:
    """Map `auto` to CUDA when present, else CPU; refuse `cuda` on a machine without it."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("--device cuda was asked for but no CUDA GPU is visible; use --device auto")
    return torch.device(device)


def set_threads(threads: int) -> None:
    """Set torch's intra-op threads.

    Small networks are overhead-bound: on a 2-core machine one thread per process is usually
    fastest, because a second thread competes with the environment and the Python loop.
    """
    if threads > 0:
        torch.set_num_threads(threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(max(threads, 1)))


PRECISIONS = ("auto", "fp32", "bf16")


@functools.cache
def cpu_supports_bf16() -> bool:
    """True where oneDNN really runs float32 products with bfloat16 inputs on this CPU.

    Decided by doing one such product, because oneDNN's own flag misleads: an AVX-512F CPU
    without AVX512-BF16 or AMX reports bf16 support, yet the bf16 matmul mode is silently
    ignored there (its products come out in float32), as on an AVX2-only CPU.
    """
    probe = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)  # private
    if probe is None or not hasattr(torch.backends.mkldnn, "matmul") or not bool(probe()):
        return False
    # 1 + 2^-10 has no bfloat16 form (8 significant bits): rounded to 1, every entry of the
    # product is exactly 256 instead of 256 (1 + 2^-10)^2 in float32
    a = torch.full((64, 256), 1.0 + 2.0**-10)
    with matmul_precision("bf16"):
        low = a @ a.t()
    return not torch.equal(low, a @ a.t())


def cpu_has_fast_bf16() -> bool:
    """True on CPUs whose matrix units multiply bfloat16 natively (Intel AMX: Sapphire Rapids
    and later), where oneDNN runs a 256x256 float32 product with bfloat16 inputs ~2.5-4x faster."""
    probe = getattr(torch.cpu, "_is_amx_tile_supported", None)  # private: absent in some torch
    return probe is not None and cpu_supports_bf16() and bool(probe())


def resolve_precision(precision: str, device: torch.device) -> str:
    """`auto` → `bf16` on a CPU with AMX, else `fp32`; refuse `bf16` where it cannot apply."""
    if precision == "auto":
        return "bf16" if device.type == "cpu" and cpu_has_fast_bf16() else "fp32"
    if precision == "bf16" and (device.type != "cpu" or not hasattr(torch.backends.mkldnn, "matmul")):
        raise UserError(f"--precision bf16 runs on the CPU with a torch whose oneDNN has a "
                        f"bf16 matmul mode (torch.backends.mkldnn.matmul), not on {device} with "
                        f"torch {torch.__version__}; use --precision fp32")
    if precision == "bf16" and not cpu_supports_bf16():
        # the mode would be ignored: the run would be float32 while its config says bf16
        raise UserError("--precision bf16 needs a CPU whose oneDNN multiplies in bfloat16 "
                        "(AVX512-BF16 or AMX), and this one does not; use --precision fp32 "
                        "(or auto)")
    return precision


@contextlib.contextmanager
def matmul_precision(precision: str) -> Iterator[None]:
    """Within the block, `bf16` lets oneDNN round the *inputs* of every float32 matrix product
    (nn.Linear, bmm, their backward passes) to bfloat16 and accumulate in float32; tensors,
    gradients and optimiser states stay float32. `fp32` changes nothing. The previous setting
    is restored on exit, so code outside the block (evaluation, other libraries) is unaffected.
    """
    if precision != "bf16":
        yield
        return
    settings = torch.backends.mkldnn.matmul
    previous = settings.fp32_precision
    settings.fp32_precision = "bf16"
    try:
        yield
    finally:
        settings.fp32_precision = previous


@contextlib.contextmanager
def flush_denormals() -> Iterator[None]:
    """Within the block, CPU float arithmetic flushes denormal numbers (< 1.2e-38) to zero.

    Adam's second moments of rarely-active units decay into denormals, and CPU arithmetic on
    them is ~30x slower (measured: a fused Adam step 3.6 ms instead of 0.13 ms); such values are
    far below Adam's ε, so flushing them changes nothing else.
    """
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


def did_you_mean(word: str, choices: Iterable[str]) -> str:
    """A ` (did you mean 'x'?)` suffix for error messages, or '' when nothing is close."""
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def rng_state(rng: np.random.Generator) -> dict:
    """The state of a NumPy generator as plain data (safe for `weights_only` loading)."""
    return rng.bit_generator.state


def set_rng_state(rng: np.random.Generator, state: dict) -> None:
    rng.bit_generator.state = state
