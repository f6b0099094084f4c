"""DDPG, TD3 and SAC end to end: collection, checkpoints, resume, and tiny tasks that must learn."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

import tdrl
from tdrl import checkpoint
from tdrl.algos import ddpg, sac, td3
from tdrl.api import resolve_config
from tdrl.envs.spaces import Spaces
from tdrl.errors import ConfigError, UserError
from tdrl.loops.offpolicy import tensor_policy

MODULES = {"ddpg": ddpg, "td3": td3, "sac": sac}
AGENTS = {"ddpg": ddpg.DDPG, "td3": td3.TD3, "sac": sac.SAC}
ENV_ID = "tdrl_test/MoveToTarget-v0"
HORIZON = 8


class MoveToTarget(gym.Env):
    """1-D: x_0 ~ U(−1, 1), a ∈ [−2, 2] moves x by a/4, reward −|x'|, truncated after 8 steps.

    The optimal policy heads for 0 (return ≈ −0.3); standing still earns ≈ −4 and moving away
    ≈ −12, so a wrong sign anywhere in the actor's objective shows. The bounds [−2, 2] check that
    the normalised actions are rescaled.
    """

    def __init__(self, render_mode: str | None = None) -> None:
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
        self.x = 0.0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-1.0, 1.0))
        return np.array([self.x], np.float32), {}

    def step(self, action: np.ndarray):
        self.x = float(np.clip(self.x + 0.25 * float(np.asarray(action).reshape(-1)[0]), -2, 2))
        return np.array([self.x], np.float32), -abs(self.x), False, False, {}


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=MoveToTarget, max_episode_steps=HORIZON)

FAST: dict[str, Any] = {"actor_hidden": (32, 32), "critic_hidden": (32, 32), "batch_size": 64,
                        "gamma": 0.9, "rho": 0.95, "actor_lr": 2e-3, "critic_lr": 2e-3,
                        "learning_starts": 200, "buffer_size": 10_000, "log_every": 200,
                        "eval_episodes": 10, "checkpoint_every": 0}


def _train(algo: str, tmp_path: Path, name: str = "run", **kw: Any) -> tdrl.api.TrainResult:
    return tdrl.train(algo, ENV_ID, run_dir=tmp_path / name, progress=False, verbose=False,
                      **(FAST | kw))


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_learns_move_to_target_and_saved_policy_acts_the_same(algo: str, tmp_path: Path) -> None:
    result = _train(algo, tmp_path, total_steps=1_200, seed=1)
    assert result.summary["eval_return_mean"] > -1.0, result.summary
    # the policy rebuilt from the checkpoint scores exactly what the in-memory agent scored
    loaded = tdrl.evaluate(result.run_dir, episodes=FAST["eval_episodes"])
    assert loaded["return_mean"] == result.summary["eval_return_mean"]


def _flipped(original):
    return lambda *args: -original(*args)


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_wrong_sign_in_actor_loss_fails_to_learn(algo: str, tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    mod = MODULES[algo]
    monkeypatch.setattr(mod, "pi_loss", _flipped(mod.pi_loss))
    result = _train(algo, tmp_path, total_steps=800, seed=1)
    assert result.summary["eval_return_mean"] < -2.0, result.summary


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_save_load_gives_identical_actions(algo: str, tmp_path: Path) -> None:
    torch.manual_seed(0)
    cfg = MODULES[algo].Config(actor_hidden=(16, 16), critic_hidden=(16, 16))
    spaces = Spaces(obs_shape=(3,), act_low=(-2.0, 0.0), act_high=(2.0, 1.0))
    agent = AGENTS[algo](cfg, spaces)
    for p in agent.actor.parameters():  # not the initial weights: load must really load
        p.data.normal_()
    path = checkpoint.save(tmp_path / "c.pt", algo, 0,
                           {"agent": {"learner": agent.state_dict(), "spaces": spaces.as_state()}},
                           tdrl.config.to_dict(cfg))
    policy = MODULES[algo].load_policy(checkpoint.load(path, algo=algo))
    reference = tensor_policy(agent.act, spaces)
    for obs in np.random.default_rng(0).normal(size=(20, 3)).astype(np.float32):
        a = policy(obs)
        assert np.array_equal(a, reference(obs))
        assert np.all(a >= [-2.0, 0.0]) and np.all(a <= [2.0, 1.0])


def _metric_rows(run_dir: Path) -> dict[int, dict[str, str]]:
    with (run_dir / "metrics.csv").open() as f:
        return {int(r["step"]): r for r in csv.DictReader(f)}


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_resume_equals_uninterrupted_run(algo: str, tmp_path: Path) -> None:
    kw = {"seed": 3, "eval_episodes": 0, "learning_starts": 100, "checkpoint_every": 160}
    full = _train(algo, tmp_path, "full", total_steps=480, **kw)
    part = _train(algo, tmp_path, "part", total_steps=240, **kw)
    resumed = tdrl.train(resume=part.run_dir, total_steps=480, progress=False, verbose=False)
    a = checkpoint.load(checkpoint.latest_checkpoint(full.run_dir / "checkpoints"))
    b = checkpoint.load(checkpoint.latest_checkpoint(resumed.run_dir / "checkpoints"))
    assert a["step"] == b["step"] == 480
    for key in ("actor", "critic", "critic_targ"):
        for name, t in a["state"]["agent"]["learner"][key].items():
            assert torch.equal(t, b["state"]["agent"]["learner"][key][name]), (key, name)
    assert torch.equal(a["state"]["agent"]["buffer"]["obs"], b["state"]["agent"]["buffer"]["obs"])
    rows_a, rows_b = _metric_rows(full.run_dir), _metric_rows(resumed.run_dir)
    assert rows_a.keys() == rows_b.keys()
    for step in rows_a:
        for col in ("loss/q", "train/episode_return"):
            assert rows_a[step].get(col) == rows_b[step].get(col), (step, col)


@pytest.mark.parametrize("num_envs", [1, 2])
def test_buffer_holds_true_final_obs_at_truncation(num_envs: int, tmp_path: Path) -> None:
    # learning_starts > total_steps: uniform random actions only, so no update runs
    result = _train("sac", tmp_path, total_steps=24, learning_starts=1_000, eval_episodes=0,
                    num_envs=num_envs, log_every=8)
    ck = checkpoint.load(checkpoint.latest_checkpoint(result.run_dir / "checkpoints"))
    buf = ck["state"]["agent"]["buffer"]
    obs, act, next_obs = buf["obs"][:, 0], buf["act"][:, 0], buf["next_obs"][:, 0]
    assert buf["size"] == 24 and act.abs().max() <= 1.0  # stored in the normalised box
    # s' is the dynamics' result for every transition, episode ends included (never a reset obs)
    torch.testing.assert_close(next_obs, (obs + 0.25 * 2.0 * act).clamp(-2, 2))
    assert buf["terminated"].sum() == 0  # time-limit truncations are not terminal
    if num_envs == 1:  # after the 8th step of each episode the next obs is a fresh start
        ends = torch.arange(HORIZON - 1, 23, HORIZON)
        assert not torch.allclose(next_obs[ends], obs[ends + 1])


def test_discrete_action_space_is_a_user_error(tmp_path: Path) -> None:
    for algo in ("ddpg", "td3", "sac"):
        with pytest.raises(UserError, match="use dqn"):
            tdrl.train(algo, "CartPole-v1", run_dir=tmp_path / algo, progress=False,
                       verbose=False, total_steps=10)


def test_config_errors_name_the_fix() -> None:
    with pytest.raises(ConfigError, match="--rho"):
        sac.Config(rho=1.0)
    with pytest.raises(ConfigError, match="--policy-delay"):
        td3.Config(policy_delay=0)
    with pytest.raises(ConfigError, match="buffer-size"):
        ddpg.Config(buffer_size=10, batch_size=256)


PRESET_ENVS = ["Pendulum-v1", "MountainCarContinuous-v0", "HalfCheetah-v5", "Hopper-v5",
               "Walker2d-v5", "Ant-v5", "Humanoid-v5"]


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_presets_exist_load_strictly_and_cite_a_source(algo: str) -> None:
    root = Path(__file__).resolve().parents[1] / "configs" / algo
    for env in PRESET_ENVS:
        path = root / f"{env}.yaml"
        assert path.read_text().startswith("#"), f"{path} must start with its source"
        notes: list[str] = []
        cfg = resolve_config(algo, env, notes=notes)
        assert cfg.env == env and notes == [f"using preset {path}"]


# ---- Pendulum-v1 learning runs (minutes): pytest -m slow ----------------------------------
# the target for SAC and TD3: evaluation return >= -200 within 15k env steps


@pytest.mark.slow
@pytest.mark.parametrize(("algo", "steps", "threshold"),
                         [("sac", 15_000, -200.0), ("td3", 15_000, -200.0),
                          ("ddpg", 20_000, -300.0)])
def test_pendulum_learns(algo: str, steps: int, threshold: float, tmp_path: Path) -> None:
    result = tdrl.train(algo, "Pendulum-v1", run_dir=tmp_path / algo, progress=False,
                        verbose=False, total_steps=steps, seed=0, eval_episodes=10)
    assert result.summary["eval_return_mean"] > threshold, result.summary
