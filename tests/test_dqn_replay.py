"""Replay memories: frame stacks across episode ends, sum-tree statistics, truncation handling."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from tdrl.envs.vector import real_next_obs
from tdrl.replay import FrameReplay, PrioritizedSampler, SumTree, UniformSampler, VectorReplay


class FlashEnv(gym.Env):
    """Random 84×84 frames; episodes end by termination or by a short time limit."""

    observation_space = gym.spaces.Box(0, 255, (84, 84), np.uint8)
    action_space = gym.spaces.Discrete(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._frame(), {}

    def _frame(self):
        return self.np_random.integers(0, 256, (84, 84), dtype=np.uint8)

    def step(self, action):
        self.t += 1
        terminated = bool(self.np_random.random() < 0.1)
        return self._frame(), float(action), terminated, False, {}


def collect(envs, memory, sampler, obs, act):  # type: ignore[no-untyped-def]
    """One env step stored as the off-policy loop stores it (SAME_STEP autoreset: the true s'
    from final_obs, the env's returned obs as the next episode's first)."""
    next_obs, rew, terminated, truncated, infos = envs.step(act)
    real_next = real_next_obs(next_obs, infos)
    if isinstance(memory, FrameReplay):
        slots, is_tr = memory.add(act, rew, real_next, terminated, truncated, next_obs)
    else:
        slots, is_tr = memory.add(obs, act, rew, real_next, terminated, truncated)
    sampler.added(slots, is_tr)
    return next_obs, infos


def _stacked_vec_env(num_envs: int) -> gym.vector.VectorEnv:
    def make():
        env = gym.wrappers.TimeLimit(FlashEnv(), max_episode_steps=7)  # truncations too
        return gym.wrappers.FrameStackObservation(env, 4)

    return gym.vector.SyncVectorEnv([make] * num_envs,
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def test_frame_stacks_equal_the_envs_stacked_observations_across_episode_ends():
    envs = _stacked_vec_env(2)
    mem = FrameReplay(capacity=60, num_envs=2, frame_shape=(84, 84))  # wraps around 3+ times
    sampler = UniformSampler(mem)
    obs, _ = envs.reset(seed=3)
    mem.reset(obs)
    expected: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}
    ended: dict[int, bool] = {}
    rng = np.random.default_rng(0)
    n_ends = 0
    for _ in range(100):
        act = rng.integers(3, size=2)
        prev = obs
        obs, infos = collect(envs, mem, sampler, obs, act)
        for e in range(2):
            done = bool("_final_obs" in infos and infos["_final_obs"][e])
            true_next = infos["final_obs"][e] if done else obs[e]
            # layout: transition, then (if the episode ended) its final frame, then the cursor
            slot = mem._slot(e, int(mem.cursor[e]) - (2 if done else 1))
            expected[slot] = (prev[e], true_next, float(act[e]))
            ended[slot] = done
            n_ends += done
    assert n_ends > 10  # many episode ends, some truncated at t = 7
    idx = torch.arange(mem.num_slots)
    ok = mem.sampleable(idx)
    assert ok.sum() > 40
    batch, discount = mem.gather(idx[ok], 0.9, 1)
    for j, slot in enumerate(idx[ok].tolist()):
        s, s_next, a = expected[slot]
        np.testing.assert_array_equal(batch.obs[j].numpy(), s)
        np.testing.assert_array_equal(batch.next_obs[j].numpy(), s_next)
        assert batch.rew[j] == a  # FlashEnv pays the action
    # episode starts (stack of 4 equal reset frames) are among the checked slots
    starts = [slot for slot in idx[ok].tolist() if mem.first[slot]]
    assert starts
    # a slot holding only an episode's final frame, or s_t awaiting its action, is no transition
    assert not ok[~mem.valid].any()
    assert torch.all(discount == 0.9)
    # 3-step returns by brute force over the recorded episodes (FlashEnv pays r = action)
    mem.n_step = 3
    ok3 = mem.sampleable(idx)
    batch3, discount3 = mem.gather(idx[ok3], 0.9, 3)
    for j, slot in enumerate(idx[ok3].tolist()):
        ret, m, cur = 0.0, 0, slot
        while True:
            ret += 0.9**m * expected[cur][2]
            m += 1
            if ended[cur] or m == 3:
                break
            cur = mem._slot(cur // mem.per_env, cur % mem.per_env + 1)
        assert batch3.rew[j].item() == pytest.approx(ret)
        assert discount3[j].item() == pytest.approx(0.9**m)
        np.testing.assert_array_equal(batch3.next_obs[j].numpy(), expected[cur][1])
    mem.n_step = 1
    # prioritised sampling over the same memory only ever returns sampleable transitions
    per = PrioritizedSampler(mem, alpha=0.6, beta_start=0.4, eps=1e-6, seed=0)
    per.added(idx, mem.valid.clone())
    drawn = per.sample(256, 0.9, 1)
    assert mem.sampleable(drawn.idx).all()
    assert len(set(drawn.idx.tolist())) > 30


def test_frame_memory_size_per_transition():
    mem = FrameReplay(capacity=1_000, num_envs=1, frame_shape=(84, 84))
    per_slot = sum(t.element_size() * t[0].numel() for t in
                   (mem.frames, mem.act, mem.rew, mem.terminated, mem.ends, mem.first, mem.valid))
    assert per_slot == 84 * 84 + 4 + 4 + 4 + 4 + 1 + 1 == 7_074
    assert per_slot * 1_000_000 / 1e9 < 7.5  # 1M Atari transitions: 7.07 GB


def test_truncated_transitions_bootstrap_from_true_final_obs_no_fake_reset_transition():
    """Corridor: obs = position; a transition must move it by ±1 (a reset one would jump)."""

    class Corridor(gym.Env):
        observation_space = gym.spaces.Box(-10, 10, (1,), np.float32)
        action_space = gym.spaces.Discrete(2)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.x = 0
            return np.array([self.x], np.float32), {}

        def step(self, a):
            self.x += 1 if a == 1 else -1
            return np.array([self.x], np.float32), 0.0, abs(self.x) >= 3, False, {}

    envs = gym.vector.SyncVectorEnv(
        [lambda: gym.wrappers.TimeLimit(Corridor(), 5)] * 3,
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    mem = VectorReplay(3_000, 3, (1,))
    sampler = UniformSampler(mem)
    obs, _ = envs.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(500):
        obs, _ = collect(envs, mem, sampler, obs, rng.integers(2, size=3))
    b = mem.base
    n = len(b)
    moved = (b.next_obs[:n, 0] - b.obs[:n, 0]).abs()
    assert torch.all(moved == 1.0)  # no fake transition from a final obs into a reset obs
    term, ends = b.terminated[:n], mem.ends[:n]
    assert torch.all(term == (b.next_obs[:n, 0].abs() >= 3).float())
    truncated = (ends == 1) & (term == 0)
    assert truncated.sum() > 10  # time-limit ends are stored with terminated = 0 ...
    assert torch.all(b.next_obs[:n][truncated].abs() < 3)  # ... and their true final s'


def test_sum_tree_prefix_search_and_totals():
    tree = SumTree(5)
    tree.update(np.arange(5), np.array([1.0, 0.0, 2.0, 3.0, 4.0]))
    assert tree.total == 10.0
    # prefix intervals: [0,1) → 0, [1,3) → 2, [3,6) → 3, [6,10) → 4
    assert tree.find(np.array([0.0, 0.99, 1.0, 2.9, 3.0, 5.9, 6.0, 9.99])).tolist() == [
        0, 0, 2, 2, 3, 3, 4, 4]
    tree.update(np.array([4]), np.array([0.5]))
    assert tree.total == 6.5


def test_sum_tree_sampling_frequencies_match_priorities():
    rng = np.random.default_rng(0)
    p = rng.random(37) ** 2
    tree = SumTree(37)
    tree.update(np.arange(37), p)
    n = 200_000
    counts = np.bincount(tree.find(rng.random(n) * tree.total), minlength=37)
    expected = n * p / p.sum()
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 70  # χ²(36 dof): 99.9% quantile ≈ 67.98; wrong sampling gives thousands


def test_prioritized_sampler_probabilities_and_importance_weights():
    mem = VectorReplay(8, 1, (1,))
    sampler = PrioritizedSampler(mem, alpha=0.5, beta_start=0.4, eps=0.0, seed=0)
    for t in range(8):
        slots, is_tr = mem.add(np.array([[t]]), np.zeros(1), np.zeros(1), np.array([[t + 1]]),
                               np.zeros(1, bool), np.zeros(1, bool))
        sampler.added(slots, is_tr)
    td = torch.tensor([1.0, 4.0, 9.0, 16.0, 0.0, 1.0, 4.0, 9.0])  # p^α = |δ|^0.5
    sampler.update_priorities(torch.arange(8), td)
    counts = np.zeros(8)
    for _ in range(2_000):
        s = sampler.sample(16, 0.9, 1)
        counts += np.bincount(s.idx.numpy(), minlength=8)
    expected = np.array([1, 2, 3, 4, 0, 1, 2, 3]) / 16
    np.testing.assert_allclose(counts / counts.sum(), expected, atol=0.01)
    s = sampler.sample(16, 0.9, 1)
    pr = np.sqrt(td.numpy()[s.idx.numpy()])
    w = (pr / pr.min()) ** -0.4  # (N P(i))^−β / max_j w_j
    np.testing.assert_allclose(s.weights.numpy(), w, rtol=1e-6)
    assert float(s.weights.max()) == 1.0
