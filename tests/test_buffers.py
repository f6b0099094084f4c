"""Replay buffer invariants and the vector-env contract: no fake transitions, true s'."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from tdrl.envs.vector import finished_episodes, make_vec_env, real_next_obs
from tdrl.replay import ReplayBuffer


def test_ring_buffer_wraps_and_keeps_the_newest():
    buf = ReplayBuffer(5, (2,), (), act_dtype=np.int64)
    for t in range(7):
        obs = np.full((1, 2), t, dtype=np.float32)
        buf.add(obs, np.array([t]), np.array([float(t)]), obs + 0.5, np.array([t == 6]))
    assert len(buf) == 5 and buf.pos == 2
    assert sorted(buf.rew.tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]
    assert torch.equal(buf.next_obs[:, 0] - buf.obs[:, 0], torch.full((5,), 0.5))
    assert buf.terminated.tolist() == [0.0, 1.0, 0.0, 0.0, 0.0]  # slot 1 holds step 6


def test_sampling_is_seeded_and_state_dict_round_trips():
    def filled(seed):
        buf = ReplayBuffer(50, (3,), (2,), seed=seed)
        rng = np.random.default_rng(0)
        for _ in range(10):
            buf.add(rng.normal(size=(4, 3)), rng.normal(size=(4, 2)), rng.normal(size=4),
                    rng.normal(size=(4, 3)), rng.random(4) < 0.1)
        return buf

    a, b = filled(1), filled(1)
    assert torch.equal(a.sample(8).obs, b.sample(8).obs)
    copy = ReplayBuffer(50, (3,), (2,))
    copy.load_state_dict(a.state_dict())
    assert torch.equal(copy.sample(16).act, a.sample(16).act)  # same contents, same RNG stream


def test_vector_env_stores_true_final_obs_and_no_fake_transitions():
    """SAME_STEP autoreset: each stored (s, s') pair is a real step of one episode."""
    envs = make_vec_env("CartPole-v1", 3, wrappers=[lambda e: gym.wrappers.TimeLimit(e, 20)])
    obs, _ = envs.reset(seed=0)
    buf = ReplayBuffer(1000, (4,), (), act_dtype=np.int64)
    ended = 0
    for _ in range(100):
        act = envs.action_space.sample()
        next_obs, rew, terminated, truncated, infos = envs.step(act)
        real = real_next_obs(next_obs, infos)
        for i in np.flatnonzero(terminated | truncated):
            assert np.array_equal(real[i], infos["final_obs"][i])
            assert not np.array_equal(real[i], next_obs[i])  # next_obs is already the reset obs
        buf.add(obs, act, rew, real, terminated)
        ended += len(finished_episodes(infos))
        obs = next_obs
    assert ended > 3
    assert bool((buf.rew[: len(buf)] == 1.0).all())  # a NEXT_STEP fake step would store reward 0
    # CartPole moves a little each step: no stored s' is a freshly reset state far from s
    gap = (buf.next_obs[: len(buf)] - buf.obs[: len(buf)]).abs().max(dim=1).values
    assert float(gap.max()) < 0.5


def test_a_slab_that_crosses_the_end_wraps_to_the_front():
    buf = ReplayBuffer(5, (1,), ())
    buf.add(np.zeros((4, 1)), np.zeros(4), np.arange(4.0), np.zeros((4, 1)), np.zeros(4))
    buf.add(np.ones((3, 1)), np.ones(3), np.array([10.0, 11.0, 12.0]), np.ones((3, 1)),
            np.array([0, 0, 1]))
    assert buf.rew.tolist() == [11.0, 12.0, 2.0, 3.0, 10.0]
    assert buf.terminated.tolist() == [0.0, 1.0, 0.0, 0.0, 0.0]
    assert buf.pos == 2 and len(buf) == 5
