"""Metrics to CSV and TensorBoard, and a progress display for long runs.

Algorithms hand the loop dicts of numbers or detached tensors; only here are they turned into
Python floats, so no update step pays for a host sync.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm


def as_float(value: Any) -> float:
    if isinstance(value, torch.Tensor):
        return float(value.detach().float().mean().cpu())
    return float(value)


class MetricsLogger:
    """`metrics.csv` (step, wall time, one column per metric) plus TensorBoard event files.

    A metric that first appears late widens the CSV: the file is rewritten with the new header,
    so every row always has every column (empty where not logged at that step).
    """

    def __init__(self, run_dir: Path, resume_step: int | None = None, tensorboard: bool = True):
        self.path = Path(run_dir) / "metrics.csv"
        self.rows: list[dict[str, str]] = []
        self.columns = ["step", "wall_time"]
        self.time_offset = 0.0
        if resume_step is not None and self.path.exists():
            self._load_until(resume_step)
        self.start = time.perf_counter() - self.time_offset
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            # purge_step drops events logged after the checkpoint we resume from
            purge = None if resume_step is None else resume_step + 1
            self.writer = SummaryWriter(log_dir=str(run_dir), purge_step=purge)
        self._rewrite()

    def _load_until(self, step: int) -> None:
        with self.path.open(newline="") as f:
            reader = csv.DictReader(f)
            self.columns = list(reader.fieldnames or self.columns)
            # rows after the checkpoint are replayed by the resumed run, so they go
            self.rows = [r for r in reader if int(float(r["step"])) <= step]
        if self.rows and self.rows[-1].get("wall_time"):
            self.time_offset = float(self.rows[-1]["wall_time"])

    def _rewrite(self) -> None:
        tmp = self.path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.columns)
            writer.writeheader()
            writer.writerows(self.rows)
        tmp.replace(self.path)

    def log(self, step: int, metrics: Mapping[str, Any]) -> dict[str, float]:
        values = {k: as_float(v) for k, v in metrics.items()}
        row = {"step": str(int(step)), "wall_time": f"{time.perf_counter() - self.start:.3f}"}
        row.update({k: repr(v) for k, v in values.items()})
        self.rows.append(row)
        new = [k for k in values if k not in self.columns]
        if new:
            self.columns += new
            self._rewrite()
        else:
            with self.path.open("a", newline="") as f:
                csv.DictWriter(f, fieldnames=self.columns).writerow(row)
        if self.writer is not None:
            for k, v in values.items():
                if math.isfinite(v):
                    self.writer.add_scalar(k, v, int(step))
        return values

    def flush(self) -> None:
        if self.writer is not None:
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


class Progress:
    """A tqdm bar on a terminal; plain periodic lines otherwise (CI logs stay readable)."""

    def __init__(self, total: int, desc: str, initial: int = 0, every_s: float = 15.0,
                 interactive: bool | None = None, enabled: bool = True):
        self.total, self.desc, self.every_s, self.enabled = total, desc, every_s, enabled
        self.interactive = sys.stderr.isatty() if interactive is None else interactive
        self.step = initial
        self.t0 = time.perf_counter()
        self.step0 = initial
        self.last_print = self.t0
        self.info: dict[str, float] = {}
        self.bar = None
        if enabled and self.interactive:
            self.bar = tqdm(total=total, initial=initial, desc=desc, unit="step",
                            dynamic_ncols=True, smoothing=0.05)

    def update(self, step: int, **info: float) -> None:
        if not self.enabled:
            return
        self.info.update({k: as_float(v) for k, v in info.items()})
        if self.bar is not None:
            self.bar.update(step - self.step)
            if info:
                self.bar.set_postfix({k: f"{v:.3g}" for k, v in self.info.items()}, refresh=False)
        self.step = step
        now = time.perf_counter()
        if self.bar is None and (now - self.last_print >= self.every_s or step >= self.total):
            self.last_print = now
            print(self.line(), file=sys.stderr, flush=True)

    def line(self) -> str:
        elapsed = time.perf_counter() - self.t0
        rate = (self.step - self.step0) / elapsed if elapsed > 0 else 0.0
        eta = max(self.total - self.step, 0) / rate if rate > 0 else float("nan")
        parts = [f"[{self.desc}] {self.step}/{self.total} ({100 * self.step / max(self.total, 1):.0f}%)",
                 f"{rate:.0f} steps/s"]
        parts += [f"{k} {v:.3g}" for k, v in self.info.items()]
        if math.isfinite(eta):
            parts.append(f"ETA {time.strftime('%H:%M:%S', time.gmtime(eta))}")
        return " | ".join(parts)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
