"""Experiment tracking beside metrics.csv and TensorBoard: Weights & Biases, offline by default.

    tdrl train sac --env Pendulum-v1 --track wandb        # offline: no account, no network
    WANDB_MODE=online tdrl train ...                      # sync to a W&B account instead
    wandb sync runs/<run>/wandb/offline-run-*             # upload an offline run later

The W&B run lives in `<run dir>/wandb/`, is named after the run dir and takes the resolved
config; a resumed tdrl run continues the same W&B run (its id is derived from the run dir).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any, Literal

from tdrl.errors import UserError

TRACKERS = ("none", "wandb")
Track = Literal["none", "wandb"]


class WandbTracker:
    """Forwards every logged row to `wandb.log` at the run's env step."""

    def __init__(self, run_dir: Path, algo: str, config: dict[str, Any]):
        try:
            import wandb
        except ImportError as e:
            raise UserError("--track wandb needs the wandb package; pip install 'tdrl[track]'") from e
        os.environ.setdefault("WANDB_MODE", "offline")  # no account or network needed
        os.environ.setdefault("WANDB_SILENT", "true")
        run_id = hashlib.sha1(str(Path(run_dir).resolve()).encode()).hexdigest()[:16]
        self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", "tdrl"), id=run_id,
                              name=Path(run_dir).name, dir=str(run_dir), resume="allow",
                              config={"algo": algo, **config}, job_type=algo)

    def log(self, step: int, values: dict[str, float]) -> None:
        self.run.log(values, step=int(step))

    def close(self) -> None:
        self.run.finish()


def make_tracker(kind: str, run_dir: Path, algo: str, config: dict[str, Any]) -> WandbTracker | None:
    if kind == "none":
        return None
    if kind == "wandb":
        return WandbTracker(run_dir, algo, config)
    raise UserError(f"--track takes one of {', '.join(TRACKERS)}, got '{kind}'")
