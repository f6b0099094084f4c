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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tdrl import checkpoint
from tdrl.config import load_yaml, save_yaml, to_dict
from tdrl.errors import CheckpointError, UserError
from tdrl.evaluation import Policy, evaluate_policy
from tdrl.logger import MetricsLogger, Progress
from tdrl.utils import rng_state, set_rng_state


@dataclass(frozen=True)
class Every:
    """"Every n steps", decided on absolute step counts: due when the steps (prev, step] cross a
    multiple of n. n = 0 never fires. Because only absolute steps count, a resumed run fires at
    the same steps as an uninterrupted one, whatever step it resumed from."""

    n: int

    def due(self, prev: int, step: int) -> bool:
        return self.n > 0 and step // self.n > prev // self.n


class EpisodeStats:
    """Returns and lengths of the episodes finished since the last log line, and the clocks that
    give every algorithm the same `charts/*` columns (kept in checkpoints: a resumed run logs
    what the uninterrupted one would)."""

    def __init__(self, step: int) -> None:
        self.returns: list[float] = []
        self.lengths: list[int] = []
        self.t_log, self.step_log = time.perf_counter(), step

    def add(self, episodes: list[tuple[float, int]]) -> None:
        for ret, length in episodes:
            self.returns.append(float(ret))
            self.lengths.append(int(length))

    def metrics(self, step: int) -> dict[str, float]:
        """train/episode_* (when episodes ended) and charts/sps, charts/process_time; resets."""
        now = time.perf_counter()
        out = {"charts/sps": (step - self.step_log) / max(now - self.t_log, 1e-9),
               # CPU seconds: a cost measure that a shared machine's other jobs barely disturb
               "charts/process_time": time.process_time()}
        self.t_log, self.step_log = now, step
        if self.returns:
            out["train/episode_return"] = float(np.mean(self.returns))
            out["train/episode_length"] = float(np.mean(self.lengths))
            self.returns, self.lengths = [], []
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"returns": list(self.returns), "lengths": list(self.lengths)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.returns = [float(r) for r in state["returns"]]
        self.lengths = [int(n) for n in state["lengths"]]


def rng_states(rng: np.random.Generator, *generators: torch.Generator) -> dict[str, Any]:
    """The RNG states a run's randomness flows from: NumPy's, torch's global one, and any
    torch.Generators the algorithm owns (in order)."""
    return {"numpy": rng_state(rng), "torch": torch.get_rng_state(),
            "generators": [g.get_state() for g in generators]}


def set_rng_states(state: dict[str, Any], rng: np.random.Generator,
                   *generators: torch.Generator) -> None:
    set_rng_state(rng, state["numpy"])
    torch.set_rng_state(state["torch"])
    for g, s in zip(generators, state["generators"], strict=True):
        g.set_state(s)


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

    def evaluate(self, step: int, policy: Policy, make_env: Callable[[], Any], episodes: int,
                 seed: int, best_state: Callable[[], dict[str, Any]] | None = None
                 ) -> dict[str, float]:
        """Whole-episode evaluation of a deterministic policy, logged as eval/return_mean and
        eval/return_std at `step`; with `best_state`, checkpoints/best.pt keeps the state of
        the best evaluation so far. Returns eval_return_mean / eval_return_std."""
        if not episodes:
            return {}
        result = evaluate_policy(make_env(), policy, episodes, seed=seed)
        self.log(step, {"eval/return_mean": result["return_mean"],
                        "eval/return_std": result["return_std"]})
        summary = {"eval_return_mean": result["return_mean"],
                   "eval_return_std": result["return_std"]}
        if best_state is not None and result["return_mean"] > self.best_summary().get(
                "best_eval_return_mean", -float("inf")):
            checkpoint.save(self.best_path, self.algo, step,
                            {**best_state(), "eval_return_mean": result["return_mean"]},
                            to_dict(self.cfg))
        return summary

    @property
    def best_path(self) -> Path:
        return self.checkpoint_dir / "best.pt"  # not step_*.pt: never pruned, never resumed from

    def best_summary(self) -> dict[str, Any]:
        """best_eval_return_mean and best_eval_step of best.pt, if there is one."""
        if not self.best_path.exists():
            return {}
        best = checkpoint.load(self.best_path)
        return {"best_eval_return_mean": float(best["state"]["eval_return_mean"]),
                "best_eval_step": int(best["step"])}

    def close(self) -> None:
        self.logger.close()


def _version() -> str:
    from tdrl import __version__

    return __version__
