"""Metrics to CSV and TensorBoard, and a progress display for long runs.

Algorithms hand the loop dicts of numbers or detached tensors; only here are they turned into
Python floats, so no update step pays for a host sync.
"""

from __future__ import annotations

import csv
import math
import sys
import threading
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


def _row_step(row: dict[str | None, Any]) -> int | None:
    """A row's step, or None when it has none that parses (or has stray extra fields)."""
    if None in row:  # more fields than the header: a line glued to another
        return None
    value = _number(row.get("step"))
    return int(value) if value is not None and value >= 0 else None


def _number(text: Any) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _quiet_event_writer_threads() -> None:
    """TensorBoard writes events on a background thread; when that write fails (ENOSPC), the
    thread dies and Python prints its traceback, then the same error is raised again in the
    training thread at the next add_scalar/flush/close, where tdrl turns it into one line. The
    first copy is only noise above that line, so it is not printed. Checked at every logger:
    whoever replaced threading.excepthook since (a test runner, a notebook) is wrapped too."""
    if getattr(threading.excepthook, "_tdrl_quiet", False):
        return
    from tensorboard.summary.writer.event_file_writer import _AsyncWriterThread

    previous = threading.excepthook

    def hook(args: threading.ExceptHookArgs) -> None:
        if isinstance(args.thread, _AsyncWriterThread) and isinstance(args.exc_value, OSError):
            return  # re-raised by the writer in the thread that logs
        previous(args)

    hook._tdrl_quiet = True  # type: ignore[attr-defined]
    threading.excepthook = hook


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
        elif resume_step:
            print(f"warning: {self.path} is missing; the metrics history before step "
                  f"{resume_step} is gone and the file restarts at the resumed step",
                  file=sys.stderr)
        self.start = time.perf_counter() - self.time_offset
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            _quiet_event_writer_threads()

            # purge_step drops events logged after the checkpoint we resume from
            purge = None if resume_step is None else resume_step + 1
            self.writer = SummaryWriter(log_dir=str(run_dir), purge_step=purge)
        self._rewrite()

    def _load_until(self, step: int) -> None:
        """Keep the rows up to the checkpoint's step; rows that do not parse (a garbage or
        half-written line, an empty step) are dropped with one warning, not a traceback."""
        bad: list[int] = []
        try:
            with self.path.open(newline="", errors="replace") as f:
                # NUL bytes (a file cut by a crash) stop Python < 3.11's csv reader; drop them
                reader = csv.DictReader(line.replace("\0", "") for line in f)
                columns = list(reader.fieldnames or [])
                if columns[:1] != ["step"] or any(c is None or not c.strip() for c in columns):
                    print(f"warning: {self.path} has no valid header (step,wall_time,...); its "
                          f"rows are dropped and the file restarts at step {step}", file=sys.stderr)
                    return
                self.columns = columns
                for row in reader:
                    at = _row_step(row)
                    if at is None:
                        bad.append(reader.line_num)
                    elif at <= step:  # rows after the checkpoint are replayed by the resumed run
                        self.rows.append({k: v for k, v in row.items() if k in columns})
        except csv.Error as e:  # e.g. a NUL byte: keep what was read before it
            print(f"warning: {self.path} is unreadable past line {reader.line_num} ({e}); "
                  f"the rows after it are dropped", file=sys.stderr)
        if bad:
            print(f"warning: {self.path}: skipped {len(bad)} unparsable row"
                  f"{'s' if len(bad) > 1 else ''} (line {', '.join(map(str, bad[:5]))}"
                  f"{', ...' if len(bad) > 5 else ''})", file=sys.stderr)
        offsets = (_number(row.get("wall_time")) for row in reversed(self.rows))
        self.time_offset = next((t for t in offsets if t is not None), 0.0)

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
        if self.writer is not None:  # NaN and inf too: a divergence shows in TensorBoard
            for k, v in values.items():
                self.writer.add_scalar(k, v, int(step))
        return values

    def flush(self) -> None:
        if self.writer is not None:
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def format_duration(seconds: float) -> str:
    """H:MM:SS, with whole days in front past 24 h ('3d 04:05:06'); any size, no wrap-around."""
    total = int(max(seconds, 0.0))
    days, rest = divmod(total, 86_400)
    hours, rest = divmod(rest, 3_600)
    clock = f"{hours:02d}:{rest // 60:02d}:{rest % 60:02d}"
    return f"{days}d {clock}" if days else clock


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
            parts.append(f"ETA {format_duration(eta)}")
        return " | ".join(parts)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
