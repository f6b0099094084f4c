"""Small helpers shared by every algorithm: seeding, devices, threads."""

from __future__ import annotations

import difflib
import os
import random
from collections.abc import Iterable

import numpy as np
import torch

from tdrl.errors import UserError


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


def did_you_mean(word: str, choices: Iterable[str]) -> str:
    """A ` (did you mean 'x'?)` suffix for error messages, or '' when nothing is close."""
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def rng_state(rng: np.random.Generator) -> dict:
    """The state of a NumPy generator as plain data (safe for `weights_only` loading)."""
    return rng.bit_generator.state


def set_rng_state(rng: np.random.Generator, state: dict) -> None:
    rng.bit_generator.state = state
