"""The loaded policy (`tdrl.load`): one observation or a batch, deterministic or sampled."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

import tdrl
from tdrl.errors import UserError

# one tiny run per algorithm, as the export tests train them (Pendulum: actions in [-2, 2])
from test_export import RUNS  # tests/ is on sys.path


@pytest.fixture(scope="module")
def policies(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("policies")
    out = {}
    for algo, (env, params) in RUNS.items():
        run = tdrl.train(algo, env, run_dir=root / algo, progress=False, verbose=False,
                         use_preset=False, **params)
        out[algo] = tdrl.load(run.run_dir)
    return out


def observations(algo: str, n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    if RUNS[algo][0] == "CartPole-v1":
        return rng.uniform(-0.2, 0.2, (n, 4)).astype(np.float32)
    theta = rng.uniform(-np.pi, np.pi, n)
    return np.stack([np.cos(theta), np.sin(theta), rng.uniform(-8, 8, n)], 1).astype(np.float32)


@pytest.mark.parametrize("algo", sorted(RUNS))
def test_a_batch_acts_as_its_observations_one_by_one(algo: str, policies: dict) -> None:
    _, _, policy = policies[algo]
    obs = observations(algo, 7)
    batch = np.asarray(policy(obs))
    singles = np.stack([np.asarray(policy(o)) for o in obs])
    assert batch.shape[0] == 7
    np.testing.assert_allclose(batch, singles, rtol=0, atol=1e-6)
    if algo in ("dqn", "vpg"):
        assert isinstance(policy(obs[0]), int) and batch.dtype == np.int64


@pytest.mark.parametrize("algo", sorted(RUNS))
def test_deterministic_false_samples_repeatably_from_the_behaviour_policy(
        algo: str, policies: dict) -> None:
    _, cfg, policy = policies[algo]
    obs = np.repeat(observations(algo, 1), 4000, axis=0)
    torch.manual_seed(5)
    a = np.asarray(policy(obs, deterministic=False))
    torch.manual_seed(5)
    b = np.asarray(policy(obs, deterministic=False))
    np.testing.assert_array_equal(a, b)  # torch's global generator makes it repeatable
    mode = np.asarray(policy(obs[0]))
    if algo == "dqn":  # ε-greedy, ε = eps_end: the other action in ε / 2 of the draws
        assert abs(np.mean(a != mode) - cfg.eps_end / 2) < 0.015
    elif algo in ("ddpg", "td3"):  # μ(s) + N(0, σ²), clipped: at most σ · 2 in env units
        assert 0.0 < np.std(a) <= 1.05 * 2.0 * cfg.action_noise
        assert np.all(np.abs(a) <= 2.0 + 1e-6)
    elif algo == "vpg":  # both actions drawn (their frequencies: the test below)
        assert set(np.unique(a)) == {0, 1}
    else:  # SAC, PPO: continuous draws spread around the mode, inside the bounds
        assert np.std(a) > 0.01 and np.all(np.abs(a) <= 2.0 + 1e-6)


def test_a_wrong_shape_is_one_line(policies: dict) -> None:
    _, _, policy = policies["sac"]
    with pytest.raises(UserError, match=r"observation of shape \(2,\); this policy takes \(3,\)"):
        policy(np.zeros(2))


def test_vpg_samples_match_its_softmax(policies: dict) -> None:
    """The categorical draws' frequencies match π_θ(a|s) computed from the network."""
    _, _, policy = policies["vpg"]
    obs = observations("vpg", 1)
    x = torch.as_tensor(policy.prepare(obs))
    probs = policy.mode.__self__(x)[0].exp().detach().numpy()  # CategoricalPolicy: log π(·|s)
    torch.manual_seed(0)
    draws = np.asarray(policy(np.repeat(obs, 20_000, axis=0), deterministic=False))
    freq = np.bincount(draws, minlength=len(probs)) / len(draws)
    np.testing.assert_allclose(freq, probs, atol=0.015)


def test_gaussian_exploration_adds_sigma_noise_and_clips() -> None:
    from tdrl.policy import gaussian_exploration

    torch.manual_seed(0)
    mid = gaussian_exploration(lambda obs: torch.zeros(len(obs), 2), 0.3)(torch.zeros(50_000, 1))
    assert abs(mid.std().item() - 0.3) < 0.005 and abs(mid.mean().item()) < 0.005
    edge = gaussian_exploration(lambda obs: torch.ones(len(obs), 2), 0.3)(torch.zeros(1000, 1))
    assert edge.max().item() == 1.0 and (edge == 1.0).float().mean().item() > 0.4  # clipped

