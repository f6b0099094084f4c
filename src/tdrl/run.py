"""The run directory: config, metrics, TensorBoard events and checkpoints of one training run.

    runs/<algo>-<env>-s<seed>-<timestamp>/
        config.yaml      fully resolved config (+ `algo`), enough to rerun or resume
        meta.yaml        versions, command line, start time
        metrics.csv      step, wall_time, one column per logged metric
        events.out.*     TensorBoard
        checkpoints/     step_<N>.pt, written atomically
"""

from __future__ import annotations

import math
import os
import platform
import signal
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


class NonFiniteError(UserError):
    """A loss, a parameter or an env value became NaN or ±inf: the run stops before it saves it."""


FIXES = {
    "loss": "lower the learning rates (e.g. --lr, --actor-lr, --critic-lr) or clip gradients",
    "parameters": "lower the learning rates or clip gradients",
    "env": "check the env: it returned a non-finite reward or observation",
}


def non_finite(step: int, quantity: str, kind: str, run_dir: Path) -> NonFiniteError:
    latest = checkpoint.latest_checkpoint(run_dir / "checkpoints")
    kept = f"the last good checkpoint is {latest}" if latest else "no checkpoint was written"
    return NonFiniteError(f"{quantity} is not finite at step {step}; {FIXES[kind]} ({kept})")


def check_env_values(step: int, rew: np.ndarray, obs: np.ndarray, run_dir: Path) -> None:
    """Stop on a NaN / inf reward or observation from the env (one vector test per step)."""
    if not np.isfinite(rew).all():
        raise non_finite(step, "the env's reward", "env", run_dir)
    if obs.dtype.kind == "f" and not np.isfinite(obs).all():
        raise non_finite(step, "the env's observation", "env", run_dir)


def _non_finite_tensor(state: Any, skip: tuple[str, ...] = ("buffer", "memory", "d_expert",
                                                           "d_online")) -> str | None:
    """The key path of the first floating tensor in `state` holding NaN or inf, else None;
    replay memories are skipped (their observations are checked as they arrive)."""
    stack: list[tuple[str, Any]] = [("", state)]
    while stack:
        path, value = stack.pop()
        if isinstance(value, torch.Tensor):
            if value.is_floating_point() and not bool(torch.isfinite(value).all()):
                return path
        elif isinstance(value, dict):
            stack += [(f"{path}/{k}" if path else str(k), v) for k, v in value.items()
                      if k not in skip]
        elif isinstance(value, (list, tuple)):
            stack += [(f"{path}[{i}]", v) for i, v in enumerate(value)]
    return None


class Signals:
    """SIGINT / SIGTERM ask the loop to stop at its next safe point (after the current step),
    where it writes a checkpoint; a second signal stops at once."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        if sys.platform == "win32" or not _main_thread():
            return  # signal handlers can only be set from the main thread
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum: int, frame: Any) -> None:
        if self.received is not None:  # second Ctrl-C: no more waiting
            self.restore()
            raise KeyboardInterrupt
        self.received = signum

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


class Interrupted(UserError):
    """The run stopped on SIGINT / SIGTERM after writing a checkpoint; exit 130 / 143."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.exit_code = 128 + signum


class RunLock:
    """An OS file lock on `<run dir>/.lock`, held while a process trains in it; the kernel
    releases it when the process dies, so a killed run never leaves a stale lock."""

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / ".lock"
        self.fd: int | None = None

    def acquire(self) -> None:
        import fcntl

        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise UserError(f"run dir '{self.path.parent}' is in use by PID {holder}; wait for "
                            f"it to finish (or stop it) before training or resuming here") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self.fd = fd

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing drops the flock
            self.fd = None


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
    signals: Signals = field(init=False, default_factory=Signals)
    lock: RunLock = field(init=False)
    tracker: Any = field(init=False, default=None)  # tdrl.tracking: W&B, when asked for

    def __post_init__(self) -> None:
        self.dir = Path(self.dir)
        resume_step = self.resume_payload["step"] if self.resume_payload else None
        self.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        # before config.yaml: a second train / resume of this dir must not rewrite it
        self.lock = RunLock(self.dir)
        self.lock.acquire()
        self.signals.install()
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
            checkpoint.ensure_writable(Path(run_dir))  # before hours of work, not at the first save
            folder = Path(run_dir) / "checkpoints"
            checkpoint.clean_stale_temp(folder)
            latest, skipped = checkpoint.latest_good_checkpoint(folder)
            if latest is None and skipped:
                raise CheckpointError(
                    f"run '{run_dir}' has no intact checkpoint to resume from ({skipped[0][1]}); "
                    f"start it again without --resume")
            if latest is None:  # killed before its first checkpoint: nothing to lose, start over
                print(f"run '{run_dir}' has no checkpoint yet; training it from step 0",
                      file=sys.stderr)
                return cls(algo, cfg, Path(run_dir), progress_enabled=progress)
            if skipped:
                print(checkpoint.skipped_warning(skipped, latest), file=sys.stderr)
            payload = checkpoint.load(latest, algo=algo)
            return cls(algo, cfg, Path(run_dir), resume_payload=payload, progress_enabled=progress)
        if run_dir is None:
            run_dir = default_run_dir(algo, cfg.env, cfg.seed)
        elif (Path(run_dir) / "config.yaml").exists():
            raise UserError(
                f"run dir '{run_dir}' already holds a run; pass --resume {run_dir} to continue it "
                f"or choose another --run-dir"
            )
        checkpoint.ensure_writable(Path(run_dir))
        checkpoint.clean_stale_temp(Path(run_dir) / "checkpoints")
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
        """Write one row; a non-finite value is written too (the user sees it), then the run
        stops with one line naming it."""
        values = self.logger.log(step, metrics)
        self.last_logged.update(values)
        if self.tracker is not None:
            self.tracker.log(step, values)
        self.check_metrics(step, values)
        return values

    def track(self, kind: str) -> None:
        """Also send every logged row to an experiment tracker (`tdrl.tracking`)."""
        from tdrl.tracking import make_tracker

        self.tracker = make_tracker(kind, self.dir, self.algo, to_dict(self.cfg))

    def check_metrics(self, step: int, values: dict[str, float]) -> None:
        """Stop on the first non-finite logged value (losses, Q-values, returns): checked when
        the loop logs, so the updates themselves never wait for the host."""
        for key, value in values.items():
            if not math.isfinite(value):
                self.logger.flush()
                raise non_finite(step, key, "loss", self.dir)

    @property
    def stop_requested(self) -> bool:
        """Whether SIGINT / SIGTERM arrived since the run started."""
        return self.signals.received is not None

    def check_stop(self, step: int, state: Callable[[], dict[str, Any]]) -> None:
        """At a safe point of the loop: after SIGINT / SIGTERM, checkpoint and stop."""
        if self.stop_requested:
            self.stop(step, state())

    def stop(self, step: int, state: dict[str, Any]) -> None:
        """Write `state` as a checkpoint and stop with the signal's exit code (130 / 143)."""
        signum = self.signals.received or signal.SIGINT
        path = self.save_checkpoint(step, state)
        name = signal.Signals(signum).name
        raise Interrupted(f"{name} at step {step}: saved {path}; continue with: "
                          f"tdrl train --resume {self.dir}", signum)

    def save_checkpoint(self, step: int, state: dict[str, Any]) -> Path:
        bad = _non_finite_tensor(state)
        if bad is not None:  # never replace a good checkpoint by a broken one
            raise non_finite(step, f"the checkpoint's {bad}", "parameters", self.dir)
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
        if self.tracker is not None:
            self.tracker.close()
            self.tracker = None
        self.signals.restore()
        self.lock.release()


def _version() -> str:
    from tdrl import __version__

    return __version__
