"""The short soak: a SAC run killed with SIGKILL at random times (before its first checkpoint,
then anywhere, checkpoint writes included) and resumed ends bit for bit like an uninterrupted
run, and no process prints a traceback (benchmarks/soak.py runs every family)."""

from __future__ import annotations

import random
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from soak import soak


def test_killed_and_resumed_run_equals_the_uninterrupted_one(tmp_path: Path) -> None:
    row = soak("sac", kills=3, root=tmp_path, rng=random.Random(1))
    assert row["exit_codes"] == [0, 0]
    assert row["kills"] >= 1 and row["kills_before_first_checkpoint"] >= 1
    assert row["identical"], row["differences"]
    assert row["tracebacks"] == 0
