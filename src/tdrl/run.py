"""The run directory: config, metrics, TensorBoard events and checkpoints of one training run.

    runs/<algo>-<env>-s<seed>-<timestamp>/
        config.yaml      fully resolved config (+ `algo`), enough to rerun or resume
        meta.yaml        versions, command line, start time
        metrics.csv      step, wall_time, one column per logged metric
        events.out.*     TensorBoard
        checkpoints/     step_<N>.pt, written atomically
"""

from __future__ import annotations

import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tdrl import checkpoint
from tdrl.config import load_yaml, save_yaml, to_dict
from tdrl.errors import CheckpointError, UserError
from tdrl.logger import MetricsLogger, Progress


def default_run_dir(algo: str, env: str, seed: int, root: Path = Path("runs")) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = root / f"{algo}-{env.replace('/', '-')}-s{seed}-{stamp}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def read_run_config(run_dir: Path) -> tuple[str, dict[str, Any]]:
    """(algo, config fields) stored in a run directory."""
    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        raise UserError(f"'{run_dir}' is not a tdrl run directory (no config.yaml); pass a run dir")
    data = load_yaml(path)
    algo = data.pop("algo", None)
    if not isinstance(algo, str):
        raise UserError(f"'{path}' names no algorithm (key 'algo'); it was not written by tdrl")
    return algo, data


@dataclass
class Run:
    """Everything an algorithm's `train()` needs besides its math."""

    algo: str
    cfg: Any
    dir: Path
    resume_payload: dict | None = None
    progress_enabled: bool = True
    keep_checkpoints: int = 3
    logger: MetricsLogger = field(init=False)
    last_logged: dict[str, float] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.dir = Path(self.dir)
        resume_step = self.resume_payload["step"] if self.resume_payload else None
        self.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        save_yaml(self.dir / "config.yaml", {"algo": self.algo, **to_dict(self.cfg)})
        if resume_step is None:
            save_yaml(self.dir / "meta.yaml", {
                "tdrl_version": _version(),
                "torch": str(torch.__version__),
                "numpy": str(np.__version__),
                "python": platform.python_version(),
                "platform": platform.platform(),
                "command": " ".join(sys.argv),
                "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            })
        self.logger = MetricsLogger(self.dir, resume_step=resume_step)

    @classmethod
    def open(cls, algo: str, cfg: Any, run_dir: Path | None = None, resume: bool = False,
             progress: bool = True) -> Run:
        """A fresh run dir, or (resume=True) an existing one continued from its last checkpoint."""
        if resume:
            assert run_dir is not None
            latest = checkpoint.latest_checkpoint(Path(run_dir) / "checkpoints")
            if latest is None:
                raise CheckpointError(
                    f"run '{run_dir}' has no checkpoint to resume from; start it again without --resume"
                )
            payload = checkpoint.load(latest, algo=algo)
            return cls(algo, cfg, Path(run_dir), resume_payload=payload, progress_enabled=progress)
        if run_dir is None:
            run_dir = default_run_dir(algo, cfg.env, cfg.seed)
        elif (Path(run_dir) / "config.yaml").exists():
            raise UserError(
                f"run dir '{run_dir}' already holds a run; pass --resume {run_dir} to continue it "
                f"or choose another --run-dir"
            )
        return cls(algo, cfg, Path(run_dir), progress_enabled=progress)

    @property
    def checkpoint_dir(self) -> Path:
        return self.dir / "checkpoints"

    @property
    def start_step(self) -> int:
        return self.resume_payload["step"] if self.resume_payload else 0

    @property
    def resume_state(self) -> dict | None:
        return self.resume_payload["state"] if self.resume_payload else None

    def progress(self, total: int, desc: str | None = None) -> Progress:
        return Progress(total, desc or self.algo, initial=self.start_step, enabled=self.progress_enabled)

    def log(self, step: int, metrics: dict[str, Any]) -> dict[str, float]:
        values = self.logger.log(step, metrics)
        self.last_logged.update(values)
        return values

    def save_checkpoint(self, step: int, state: dict[str, Any]) -> Path:
        path = checkpoint.save(checkpoint.checkpoint_path(self.checkpoint_dir, step), self.algo,
                               step, state, to_dict(self.cfg))
        self.logger.flush()
        for _, old in checkpoint.list_checkpoints(self.checkpoint_dir)[: -self.keep_checkpoints]:
            old.unlink(missing_ok=True)
        return path

    def close(self) -> None:
        self.logger.close()


def _version() -> str:
    from tdrl import __version__

    return __version__
