"""Tiny environments for the policy-gradient tests (registered under `pgtest/`), and the tests
of the rollout collector that use them: SAME_STEP autoreset, truncation bootstrapping, masks."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from tdrl.envs.spaces import check_spaces
from tdrl.envs.vector import make_vec_env
from tdrl.loops.onpolicy import Collector
from tdrl.onpolicy import make_policy, next_state_values


def space_info(obs_space, act_space, env_id):  # type: ignore[no-untyped-def]
    return check_spaces(obs_space, act_space, "vpg", env_id, actions="either")


class _Env(gym.Env):
    def __init__(self, render_mode: str | None = None):
        self.render_mode = render_mode


class TwoArmedBandit(_Env):
    """One step per episode; arm a pays N(MEANS[a], 1). The observation is a constant 1."""

    MEANS = (1.0, 2.0)
    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        return np.ones(1, np.float32), {}

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict]:
        reward = self.MEANS[int(action)] + float(self.np_random.normal())
        return np.ones(1, np.float32), reward, True, False, {}


class Sign(_Env):
    """Observe ±1, pay 1 for action 1 on +1 and action 0 on −1; 8 steps per episode (opt. 8)."""

    LENGTH = 8
    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def _draw(self) -> np.ndarray:
        self.x = 1.0 if self.np_random.random() < 0.5 else -1.0
        return np.array([self.x], np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.t = 0
        return self._draw(), {}

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict]:
        reward = float(int(action) == int(self.x > 0))
        self.t += 1
        return self._draw(), reward, self.t >= self.LENGTH, False, {}


class Target(_Env):
    """Observe x ~ U(−1, 1), act a ∈ [−2, 2], pay −(a − x)²; 4 steps (optimum 0)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)

    def _draw(self) -> np.ndarray:
        self.x = float(self.np_random.uniform(-1.0, 1.0))
        return np.array([self.x], np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.t = 0
        return self._draw(), {}

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict]:
        reward = -float((float(action[0]) - self.x) ** 2)
        self.t += 1
        return self._draw(), reward, self.t >= 4, False, {}


class Counter(_Env):
    """obs = [t]; reward 1 every step; never terminates (a TimeLimit of 3 truncates it)."""

    observation_space = gym.spaces.Box(0.0, np.inf, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict]:
        self.t += 1
        return np.array([float(self.t)], np.float32), 1.0, False, False, {}


def register() -> None:
    for name, cls, limit in (("Bandit", TwoArmedBandit, None), ("Sign", Sign, None),
                             ("Target", Target, None), ("Counter", Counter, 3)):
        env_id = f"pgtest/{name}-v0"
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=cls, max_episode_steps=limit)


# ---- collector tests ---------------------------------------------------------------------

register()


def _identity_value() -> torch.nn.Module:
    """V(s) = s[0], so a stored value reveals which observation it was computed on."""
    value = torch.nn.Linear(1, 1)
    with torch.no_grad():
        value.weight.fill_(1.0)
        value.bias.zero_()
    return value


def _collector(env_id: str, num_envs: int, **kwargs: Any) -> tuple[Collector, torch.nn.Module]:
    envs = make_vec_env(env_id, num_envs)
    info = space_info(envs.single_observation_space, envs.single_action_space, env_id)
    collector = Collector(envs, info, seed=0, normalize_observations=False,
                          normalize_returns=False, gamma=0.99, **kwargs)
    collector.reset(0)
    policy = make_policy(info, (), "tanh")
    return collector, policy


def test_truncation_bootstraps_from_true_final_obs_and_no_fake_steps() -> None:
    collector, policy = _collector("pgtest/Counter-v0", 2)
    value = _identity_value()
    ro = collector.collect(policy, value, 7, torch.Generator().manual_seed(0),
                           complete_episodes=False)
    # obs cycle 0, 1, 2 | 0, 1, 2 | 0: the reset obs follows a truncation at once (SAME_STEP)
    assert ro.obs[:, 0, 0].tolist() == [0, 1, 2, 0, 1, 2, 0]
    assert ro.rew.eq(1.0).all()  # no reward-0 placeholder step after an episode end
    assert ro.truncated[:, 0].tolist() == [0, 0, 1, 0, 0, 1, 0]
    assert ro.terminated.eq(0).all()
    # the value at truncation is V(true final obs = [3]), not V(reset obs = [0])
    assert ro.final_values[:, 0].tolist() == [0, 0, 3, 0, 0, 3, 0]
    assert ro.last_values.tolist() == [1.0, 1.0]  # V(s_T): the obs after step 7 is [1]
    next_v = next_state_values(ro.values, ro.last_values, ro.terminated, ro.truncated,
                               ro.final_values)
    assert next_v[:, 0].tolist() == [1, 2, 3, 1, 2, 3, 1]


def test_complete_episode_mode_masks_the_unfinished_tail() -> None:
    collector, policy = _collector("pgtest/Counter-v0", 3)
    ro = collector.collect(policy, None, 4, torch.Generator().manual_seed(0),
                           complete_episodes=True)
    # ≥ 4 steps, then on to the episode end at 6: every kept step is in a whole episode
    assert ro.rew.shape == (6, 3)
    assert ro.mask.eq(1.0).all()
    collector.reset(1)
    ro = collector.collect(policy, None, 2, torch.Generator().manual_seed(0),
                           complete_episodes=True)
    assert ro.rew.shape == (3, 3) and ro.mask.eq(1.0).all()


def test_episode_statistics_only_from_kept_episodes() -> None:
    collector, policy = _collector("pgtest/Counter-v0", 2)
    collector.collect(policy, None, 5, torch.Generator().manual_seed(0), complete_episodes=True)
    assert collector.pop_episodes() == [(3.0, 3)] * 4
