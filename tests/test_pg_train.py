"""VPG and PPO end to end: tiny tasks that must be learned, save/load, determinism, CartPole."""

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
from tdrl.algos import ppo, vpg
from tdrl.envs import make_env
from tdrl.envs.spaces import check_spaces
from tdrl.errors import ConfigError, UserError
from test_pg_envs import register

register()

QUIET: dict[str, Any] = {"progress": False, "verbose": False, "use_preset": False}


def _vpg_sign(tmp: Path, estimator: str, **kw: Any) -> dict[str, Any]:
    return tdrl.train("vpg", env="pgtest/Sign-v0", run_dir=tmp / estimator, total_steps=6_000,
                      estimator=estimator, num_envs=8, n_steps=32, hidden=(16,), pi_lr=0.03,
                      vf_iters=10, eval_episodes=20, eval_every=0, log_every=500, seed=1,
                      **QUIET, **kw).summary


@pytest.mark.parametrize("estimator", ["return", "reward_to_go", "advantage"])
def test_vpg_learns_sign_task(tmp_path: Path, estimator: str) -> None:
    # random play scores 4 of 8; the optimum is 8
    assert _vpg_sign(tmp_path, estimator)["eval_return_mean"] >= 7.5


def test_vpg_with_the_wrong_sign_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The learning test has teeth: gradient descent on J instead of ascent loses the task."""
    monkeypatch.setattr(vpg, "policy_gradient_loss", lambda logp, psi: (logp * psi).mean())
    assert _vpg_sign(tmp_path, "reward_to_go")["eval_return_mean"] <= 1.0


def _ppo(tmp: Path, env: str, name: str, **kw: Any) -> tdrl.api.TrainResult:
    params: dict[str, Any] = {"total_steps": 8_192, "num_envs": 4, "n_steps": 64,
                              "batch_size": 64, "n_epochs": 4, "lr": 3e-3, "hidden": (16,),
                              "eval_episodes": 20, "log_every": 1_024, "seed": 2} | kw
    return tdrl.train("ppo", env=env, run_dir=tmp / name, **QUIET, **params)


def test_ppo_learns_sign_task(tmp_path: Path) -> None:
    assert _ppo(tmp_path, "pgtest/Sign-v0", "sign").summary["eval_return_mean"] >= 7.5


def test_ppo_with_the_wrong_sign_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = ppo.clipped_surrogate_loss
    monkeypatch.setattr(ppo, "clipped_surrogate_loss",
                        lambda logp, old, adv, clip: real(logp, old, -adv, clip))
    assert _ppo(tmp_path, "pgtest/Sign-v0", "sign").summary["eval_return_mean"] <= 1.0


def test_ppo_gaussian_learns_continuous_target(tmp_path: Path) -> None:
    # act a = x for reward 0; the initial mean action 0 scores 4 · E[−x²] = −4/3
    result = _ppo(tmp_path, "pgtest/Target-v0", "target", total_steps=12_288, log_std_init=-0.5)
    assert result.summary["eval_return_mean"] >= -0.1


def _rows(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "metrics.csv").open() as f:
        return [{k: v for k, v in r.items() if k != "wall_time" and not k.startswith("charts/")}
                for r in csv.DictReader(f)]


@pytest.mark.parametrize("algo", ["vpg", "ppo"])
def test_same_seed_same_metrics(tmp_path: Path, algo: str) -> None:
    kw: dict[str, Any] = {"env": "Pendulum-v1", "total_steps": 2_048, "num_envs": 2,
                          "n_steps": 256, "eval_episodes": 1, "log_every": 256, "seed": 5,
                          "normalize_obs": True, "normalize_reward": True, **QUIET}
    if algo == "ppo":
        kw |= {"batch_size": 128, "n_epochs": 2}
    else:
        kw |= {"estimator": "advantage", "vf_iters": 3}
    a = tdrl.train(algo, run_dir=tmp_path / "a", **kw)
    b = tdrl.train(algo, run_dir=tmp_path / "b", **kw)
    c = tdrl.train(algo, run_dir=tmp_path / "c", **(kw | {"seed": 6}))
    assert _rows(a.run_dir) == _rows(b.run_dir)
    assert _rows(a.run_dir) != _rows(c.run_dir)


@pytest.mark.parametrize(("algo", "env"), [("ppo", "Pendulum-v1"), ("vpg", "CartPole-v1")])
def test_save_load_gives_identical_actions(tmp_path: Path, algo: str, env: str) -> None:
    kw: dict[str, Any] = {"total_steps": 1_024, "num_envs": 2, "n_steps": 128,
                          "eval_episodes": 2, "normalize_obs": True, "seed": 3, **QUIET}
    if algo == "ppo":
        kw["batch_size"] = 64
    result = tdrl.train(algo, env=env, run_dir=tmp_path / "run", **kw)
    # the in-memory policy's final evaluation and the reloaded checkpoint's agree to float
    # rounding: on some CPUs (AVX2-only AMD EPYC) BLAS kernels round differently with the
    # tensors' memory alignment, so bit-equality is not guaranteed (1e-9 relative measured)
    reloaded = tdrl.evaluate(result.run_dir, episodes=2)
    assert reloaded["return_mean"] == pytest.approx(result.summary["eval_return_mean"], rel=1e-6)
    payload = checkpoint.load(checkpoint.latest_checkpoint(result.run_dir / "checkpoints"))
    module = vpg if algo == "vpg" else ppo
    first, second = module.load_policy(payload), module.load_policy(payload)
    env_ = make_env(env)
    obs, _ = env_.reset(seed=0)
    for _ in range(50):
        a1, a2 = first(obs), second(obs)
        np.testing.assert_array_equal(a1, a2)
        obs, *_ = env_.step(a1)
    # the normaliser travelled with the weights: without it the actions differ
    assert payload["state"]["collector"]["obs_rms"]["count"] > 1


def test_resume_of_complete_episode_vpg_replays_exactly(tmp_path: Path) -> None:
    kw: dict[str, Any] = {"env": "CartPole-v1", "estimator": "reward_to_go", "num_envs": 4,
                          "n_steps": 100, "eval_episodes": 0, "log_every": 1,
                          "checkpoint_every": 1, "seed": 4, **QUIET}
    full = tdrl.train("vpg", run_dir=tmp_path / "full", total_steps=3_000, **kw)
    part = tdrl.train("vpg", run_dir=tmp_path / "part", total_steps=1_500, **kw)
    resumed = tdrl.train(resume=part.run_dir, total_steps=3_000, progress=False, verbose=False)
    assert _rows(resumed.run_dir) == _rows(full.run_dir)


def test_config_errors_are_one_line_user_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="batch_size"):
        ppo.Config(n_steps=8, num_envs=1, batch_size=64)
    with pytest.raises(ConfigError, match="gamma"):
        vpg.Config(gamma=1.5)
    with pytest.raises(ConfigError, match="device cpu"):
        ppo.Config(device="cuda")
    with pytest.raises(UserError, match=r"Box observations.*FlattenObservation"):
        tdrl.train("ppo", env="Blackjack-v1", run_dir=tmp_path / "x", **QUIET)


def test_presets_load_strictly() -> None:
    root = Path(__file__).resolve().parent.parent / "configs"
    envs = ("CartPole-v1", "Acrobot-v1", "Pendulum-v1", "HalfCheetah-v5", "Hopper-v5")
    for algo in ("vpg", "ppo"):
        for env in envs:
            path = root / algo / f"{env}.yaml"
            assert path.read_text().startswith("#"), f"{path} must cite its source"
            cfg = tdrl.api.resolve_config(algo, env, config=path)
            assert cfg.env == env


def test_sgd_step_is_ascent_on_J() -> None:
    """θ_{k+1} = θ_k + α ĝ: one VPG step raises the probability of the better bandit arm."""
    policy = vpg.make_policy(check_spaces(*_spaces(), "vpg", "bandit", actions="either"), (), "tanh",
                             ortho_init=False)
    opt = torch.optim.SGD(policy.parameters(), lr=0.1)
    obs, act = torch.ones(2, 1), torch.tensor([0, 1])
    before = policy(obs)[0, 1].exp()
    logp, _ = policy.log_prob_entropy(obs, act)
    loss = vpg.policy_gradient_loss(logp, torch.tensor([0.0, 1.0]))  # arm 1 paid more
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert policy(obs)[0, 1].exp() > before


def _spaces() -> tuple[Any, Any]:
    import gymnasium as gym

    return gym.spaces.Box(-1, 1, (1,)), gym.spaces.Discrete(2)


@pytest.mark.slow
def test_ppo_solves_cartpole_in_100k_steps(tmp_path: Path) -> None:
    result = tdrl.train("ppo", env="CartPole-v1", run_dir=tmp_path / "ppo", seed=0,
                        progress=False, verbose=False)
    assert result.summary["eval_return_mean"] >= 475


@pytest.mark.slow
def test_vpg_advantage_reaches_450_in_200k_steps(tmp_path: Path) -> None:
    result = tdrl.train("vpg", env="CartPole-v1", run_dir=tmp_path / "vpg", seed=0,
                        progress=False, verbose=False)
    assert result.summary["eval_return_mean"] >= 450


@pytest.mark.parametrize("algo", ["ppo", "vpg"])
def test_resume_after_a_crash_mid_episode_equals_the_uninterrupted_run(algo: str,
                                                                      tmp_path: Path) -> None:
    """One env, fixed-length rollouts: checkpoints fall mid-episode; the resumed run replays the
    episode's actions from its seeded reset and ends bit for bit where the uninterrupted one does."""
    import shutil

    kw: dict[str, Any] = {"env": "CartPole-v1", "total_steps": 1_536, "n_steps": 128,
                          "checkpoint_every": 384, "eval_episodes": 0, "log_every": 128,
                          "normalize_obs": True, "normalize_reward": True, **QUIET}
    kw |= {"batch_size": 64, "n_epochs": 2} if algo == "ppo" else {"estimator": "advantage",
                                                                   "vf_iters": 2, "num_envs": 1}
    full = tdrl.train(algo, run_dir=tmp_path / "full", **kw)
    crashed = tmp_path / "crashed"
    shutil.copytree(full.run_dir, crashed)
    ckpts = checkpoint.list_checkpoints(crashed / "checkpoints")
    for _, path in ckpts[1:]:  # killed after the first kept checkpoint
        path.unlink()
    resumed = tdrl.train(resume=crashed, **QUIET)
    a = checkpoint.load(checkpoint.latest_checkpoint(full.run_dir / "checkpoints"))["state"]
    b = checkpoint.load(checkpoint.latest_checkpoint(resumed.run_dir / "checkpoints"))["state"]
    for net in ("policy", "value"):
        for name, t in a["agent"][net].items():
            assert torch.equal(t, b["agent"][net][name]), (net, name)
    assert _rows(full.run_dir) == _rows(resumed.run_dir)


class ImageBandit(gym.Env):
    """A one-step task from pixels: the bright half of a (1, 36, 36) image is the rewarded arm."""

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(0, 255, (1, 36, 36), np.uint8)
        self.action_space = gym.spaces.Discrete(2)
        self.arm = 0

    def _obs(self) -> np.ndarray:
        img = np.zeros((1, 36, 36), np.uint8)
        img[0, :, 18 * self.arm:18 * (self.arm + 1)] = 255
        return img

    def reset(self, *, seed: int | None = None, options: dict | None = None):  # type: ignore[override]
        super().reset(seed=seed)
        self.arm = int(self.np_random.integers(2))
        return self._obs(), {}

    def step(self, action: Any):  # type: ignore[override]
        return self._obs(), float(int(action) == self.arm), True, False, {}


gym.register("tdrl_test/ImageBandit-v0", entry_point=ImageBandit)


@pytest.mark.parametrize("algo", ["ppo", "vpg"])
def test_image_observations_go_through_the_nature_cnn_and_learn(algo: str, tmp_path: Path) -> None:
    kw: dict[str, Any] = {"total_steps": 2_048, "num_envs": 4, "n_steps": 32, "eval_episodes": 20,
                          "seed": 0, **QUIET}
    kw |= {"batch_size": 64, "n_epochs": 4, "lr": 1e-3} if algo == "ppo" else {
        "estimator": "advantage", "vf_iters": 5, "pi_lr": 1e-3}
    result = tdrl.train(algo, "tdrl_test/ImageBandit-v0", run_dir=tmp_path / algo, **kw)
    assert result.summary["eval_return_mean"] >= 0.9  # chance is 0.5
    _, _, policy = tdrl.load(result.run_dir)  # the saved CNN policy acts on raw uint8 images
    env = ImageBandit()
    obs, _ = env.reset(seed=3)
    assert policy(obs) == env.arm


def test_ppo_trains_on_atari_frames_with_the_atari_pipeline(tmp_path: Path) -> None:
    result = tdrl.train("ppo", "ALE/Pong-v5", run_dir=tmp_path / "pong", total_steps=256,
                        num_envs=2, n_steps=64, batch_size=64, n_epochs=1, eval_episodes=0,
                        **QUIET)
    assert result.summary["updates"] == 2
    payload = checkpoint.load(checkpoint.latest_checkpoint(result.run_dir / "checkpoints"))
    assert payload["state"]["spaces"]["obs_shape"] == [4, 84, 84]
