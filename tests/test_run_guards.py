"""A run never trains on garbage and never loses work: the non-finite guard, SIGINT / SIGTERM
checkpoints, the run-dir lock, resuming a run killed before its first checkpoint, and a failed
resume that leaves config.yaml as it was."""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

import tdrl
from tdrl import checkpoint
from tdrl.errors import UserError
from tdrl.run import Interrupted, NonFiniteError, Run, RunLock

QUIET: dict[str, Any] = {"progress": False, "verbose": False}


class NaNRewardEnv(gym.Env):
    """A 1-D walk whose reward turns NaN at step `bad_at` (counted over the env's life)."""

    def __init__(self, discrete: bool = False, bad_at: int = 30):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(2) if discrete else gym.spaces.Box(-1, 1, (1,))
        self.t, self.bad_at = 0, bad_at

    def reset(self, *, seed: int | None = None, options: dict | None = None):  # type: ignore[override]
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action: Any):  # type: ignore[override]
        self.t += 1
        rew = float("nan") if self.t >= self.bad_at else 0.0
        return np.zeros(2, np.float32), rew, False, self.t % 10 == 0, {}


gym.register("tdrl_test/NaNReward-v0", entry_point=NaNRewardEnv)
gym.register("tdrl_test/NaNRewardDiscrete-v0", entry_point=NaNRewardEnv,
             kwargs={"discrete": True})


def _finite(path: Path) -> bool:
    state = checkpoint.load(path)["state"]
    tensors: list[torch.Tensor] = []

    def walk(x: Any) -> None:
        if isinstance(x, torch.Tensor) and x.is_floating_point():
            tensors.append(x)
        elif isinstance(x, dict):
            for v in x.values():
                walk(v)

    walk(state)
    return all(bool(torch.isfinite(t).all()) for t in tensors)


def test_diverging_losses_stop_the_run_and_no_nan_checkpoint_is_written(tmp_path: Path) -> None:
    run_dir = tmp_path / "nan"
    with pytest.raises(NonFiniteError, match="not finite at step") as err:
        tdrl.train("sac", "Pendulum-v1", run_dir=run_dir, total_steps=2_000, learning_starts=100,
                   buffer_size=5_000, batch_size=32, actor_hidden=(16, 16),
                   critic_hidden=(16, 16), actor_lr=1e6, critic_lr=1e6, alpha_lr=1e6,
                   log_every=100, checkpoint_every=200, eval_episodes=0, **QUIET)
    assert "learning rate" in str(err.value)
    saved = [p for _, p in checkpoint.list_checkpoints(run_dir / "checkpoints")]
    assert all(_finite(p) for p in saved)  # the last good ones are kept, no NaN weights


@pytest.mark.parametrize(("algo", "env"), [("sac", "tdrl_test/NaNReward-v0"),
                                           ("dqn", "tdrl_test/NaNRewardDiscrete-v0"),
                                           ("ppo", "tdrl_test/NaNRewardDiscrete-v0")])
def test_a_nan_reward_from_the_env_stops_every_family(algo: str, env: str, tmp_path: Path) -> None:
    kw: dict[str, Any] = {"total_steps": 200, "eval_episodes": 0, "log_every": 50}
    if algo == "ppo":
        kw |= {"n_steps": 16, "batch_size": 16, "n_epochs": 1}
    else:
        kw |= {"learning_starts": 10, "buffer_size": 500, "batch_size": 8}
    with pytest.raises(NonFiniteError, match="reward"):
        tdrl.train(algo, env, run_dir=tmp_path / algo, **kw, **QUIET)


def test_sigint_writes_a_checkpoint_and_the_run_resumes_to_the_end(tmp_path: Path,
                                                                     monkeypatch) -> None:
    from tdrl.algos import tabular

    original, episodes = tabular._q_learning_episode, []

    def episode_then_ctrl_c(*args: Any, **kwargs: Any):  # type: ignore[no-untyped-def]
        episodes.append(1)
        if len(episodes) == 50:  # as a user's Ctrl-C in the middle of training
            signal.raise_signal(signal.SIGINT)
        return original(*args, **kwargs)

    monkeypatch.setattr(tabular, "_q_learning_episode", episode_then_ctrl_c)
    # as in a terminal, even where pytest runs as a background job (which ignores SIGINT)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _interrupt_and_resume(tmp_path, monkeypatch, tabular, original)
    finally:
        signal.signal(signal.SIGINT, before)


def _interrupt_and_resume(tmp_path: Path, monkeypatch: Any, tabular: Any, original: Any) -> None:
    run_dir = tmp_path / "int"
    kw: dict[str, Any] = {"total_steps": 400_000, "eval_episodes": 0, "log_every": 10_000}
    with pytest.raises(Interrupted, match="continue with: tdrl train --resume") as err:
        tdrl.train("q_learning", "tdrl/GridWorld-v0", run_dir=run_dir, **kw, **QUIET)
    assert err.value.exit_code == 130
    stopped_at = checkpoint.list_checkpoints(run_dir / "checkpoints")[-1][0]
    assert 0 < stopped_at < 400_000
    monkeypatch.setattr(tabular, "_q_learning_episode", original)
    done = tdrl.train(resume=run_dir, total_steps=stopped_at + 1_000, **QUIET)
    assert checkpoint.list_checkpoints(done.run_dir / "checkpoints")[-1][0] >= stopped_at + 1_000
    # the handlers are restored once the run is over
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_second_process_on_the_same_run_dir_is_refused_with_the_holders_pid(
        tmp_path: Path) -> None:
    lock = RunLock(tmp_path)
    lock.acquire()
    try:
        with pytest.raises(UserError, match=f"in use by PID {os.getpid()}"):
            RunLock(tmp_path).acquire()  # flock: a second open file description conflicts
    finally:
        lock.release()
    RunLock(tmp_path).acquire()  # released: free again


def test_a_run_killed_before_its_first_checkpoint_resumes_from_step_0(tmp_path: Path) -> None:
    cfg = tdrl.api.resolve_config("q_learning", "tdrl/GridWorld-v0", total_steps=2_000)
    run = Run.open("q_learning", cfg, tmp_path / "early", progress=False)
    run.close()  # as if killed: config.yaml, no checkpoint
    with pytest.raises(UserError, match="already holds a run"):
        tdrl.train("q_learning", "tdrl/GridWorld-v0", run_dir=tmp_path / "early", **QUIET)
    done = tdrl.train(resume=tmp_path / "early", **QUIET)
    assert checkpoint.list_checkpoints(done.run_dir / "checkpoints")[-1][0] == 2_000


def test_a_failed_resume_leaves_config_yaml_as_it_was(tmp_path: Path) -> None:
    first = tdrl.train("sac", "Pendulum-v1", run_dir=tmp_path / "r", total_steps=300,
                       learning_starts=100, buffer_size=1_000, batch_size=16,
                       actor_hidden=(16, 16), critic_hidden=(16, 16), eval_episodes=0, **QUIET)
    before = (first.run_dir / "config.yaml").read_text()
    with pytest.raises(Exception):  # noqa: B017  (the network no longer fits the checkpoint)
        tdrl.train(resume=first.run_dir, actor_hidden=(64, 64), total_steps=400, **QUIET)
    assert (first.run_dir / "config.yaml").read_text() == before
    resumed = tdrl.train(resume=first.run_dir, total_steps=400, **QUIET)
    assert resumed.summary["steps"] == 400


def test_default_checkpoints_lose_at_most_a_tenth_of_a_run(tmp_path: Path) -> None:
    run = tdrl.train("dqn", "CartPole-v1", run_dir=tmp_path / "d", total_steps=2_000,
                     learning_starts=100, eval_episodes=0, **QUIET)
    assert run.config.checkpoint_every is None and run.config.checkpoint_interval == 200
    steps = [s for s, _ in checkpoint.list_checkpoints(run.run_dir / "checkpoints")]
    assert len(steps) == 3 and steps[-1] == 2_000  # the newest 3 of ≥ 10 are kept


def test_tensorboard_shows_a_non_finite_value(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from tdrl.logger import MetricsLogger

    logger = MetricsLogger(tmp_path)
    logger.log(1, {"loss/q": float("nan"), "loss/pi": 0.5})
    logger.close()
    events = EventAccumulator(str(tmp_path))
    events.Reload()
    assert set(events.Tags()["scalars"]) >= {"loss/q", "loss/pi"}
    assert np.isnan(events.Scalars("loss/q")[0].value)
