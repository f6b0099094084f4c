"""DQN must learn: a tiny chain in seconds (and fail with a flipped sign); CartPole when slow."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import tdrl
import tdrl.algos.dqn as dqn

CHAIN_ID = "tdrl-test/Chain-v0"


class Chain(gym.Env):
    """States 0..6, start at 1, one-hot observations; 6 pays +1, 0 pays −1 (both terminal).

    Reaching +1 takes 5 steps right, so the value must be bootstrapped back along the chain;
    a random walk from 1 ends at −1 five times in six.
    """

    observation_space = gym.spaces.Box(0.0, 1.0, (7,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, render_mode=None):
        self.render_mode = render_mode

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 1
        return self._obs(), {}

    def _obs(self):
        return np.eye(7, dtype=np.float32)[self.x]

    def step(self, a):
        self.x += 1 if a == 1 else -1
        rew = 1.0 if self.x == 6 else -1.0 if self.x == 0 else 0.0
        return self._obs(), rew, self.x in (0, 6), False, {}


if CHAIN_ID not in gym.registry:
    gym.register(CHAIN_ID, entry_point=Chain, max_episode_steps=30)

FAST = dict(env=CHAIN_ID, total_steps=3_000, learning_starts=300, train_freq=1,
            gradient_steps=1, batch_size=32, hidden_sizes=(32,), lr=3e-3, gamma=0.9,
            target_update_interval=100, exploration_fraction=0.5, eps_end=0.05,
            buffer_size=5_000, eval_episodes=3, log_every=1_000, checkpoint_every=0)


def _train(tmp_path, name, **kw):
    return tdrl.train("dqn", run_dir=tmp_path / name, progress=False, use_preset=False,
                      verbose=False, **{**FAST, **kw})


@pytest.mark.parametrize("variant", [{}, {"double": True, "dueling": True, "n_step": 3},
                                     {"prioritized": True, "num_envs": 2}])
def test_dqn_solves_the_chain_within_seconds(tmp_path, variant):
    result = _train(tmp_path, "chain", **variant)
    assert result.summary["eval_return_mean"] == 1.0  # the +1 end, every episode
    ev = tdrl.evaluate(result.run_dir, episodes=2)  # the saved policy acts the same
    assert ev["return_mean"] == 1.0 and ev["length_mean"] == 5.0


def test_a_wrong_sign_in_the_target_fails_the_chain(tmp_path, monkeypatch):
    def wrong_sign(rew, terminated, discount, next_q_target, next_q_online=None):
        return rew - discount * (1.0 - terminated) * next_q_target.max(dim=1).values

    monkeypatch.setattr(dqn, "td_target", wrong_sign)
    result = _train(tmp_path, "wrong")
    assert result.summary["eval_return_mean"] < 1.0


def test_same_seed_same_network_and_resume_continues(tmp_path):
    kw = dict(total_steps=1_000, checkpoint_every=500, eval_episodes=0)
    a, b = _train(tmp_path, "a", **kw), _train(tmp_path, "b", **kw)
    pa = torch.load(sorted((a.run_dir / "checkpoints").glob("*.pt"))[-1], weights_only=True)
    pb = torch.load(sorted((b.run_dir / "checkpoints").glob("*.pt"))[-1], weights_only=True)
    for k, v in pa["state"]["agent"]["q_net"].items():
        torch.testing.assert_close(v, pb["state"]["agent"]["q_net"][k], rtol=0, atol=0)
    resumed = tdrl.train(resume=a.run_dir, progress=False, verbose=False, total_steps=1_500)
    assert resumed.summary["steps"] == 1_500
    assert resumed.summary["updates"] == 1_500 - FAST["learning_starts"]



def test_resume_after_a_crash_equals_the_uninterrupted_run(tmp_path):
    """A run killed after its first periodic checkpoint (taken at an episode end) and resumed
    ends bit for bit where the uninterrupted run ends: networks, optimiser and replay."""
    import shutil

    kw = dict(total_steps=1_500, checkpoint_every=500, eval_episodes=0)
    full = _train(tmp_path, "full", **kw)
    crashed = tmp_path / "crashed"
    shutil.copytree(full.run_dir, crashed)
    ckpts = sorted((crashed / "checkpoints").glob("step_*.pt"))
    assert len(ckpts) >= 2
    for path in ckpts[1:]:  # as if the process died before writing these
        path.unlink()
    resumed = tdrl.train(resume=crashed, progress=False, verbose=False)
    pf = torch.load(sorted((full.run_dir / "checkpoints").glob("step_*.pt"))[-1],
                    weights_only=True)
    pr = torch.load(sorted((resumed.run_dir / "checkpoints").glob("step_*.pt"))[-1],
                    weights_only=True)
    assert pf["step"] == pr["step"] == 1_500
    for key in ("q_net", "target_net"):
        for k, v in pf["state"]["agent"][key].items():
            assert torch.equal(v, pr["state"]["agent"][key][k]), (key, k)
    assert torch.equal(pf["state"]["agent"]["memory"]["base"]["obs"],
                       pr["state"]["agent"]["memory"]["base"]["obs"])


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cartpole_reaches_500_within_50k_steps(tmp_path, seed):
    """The preset (configs/dqn/CartPole-v1.yaml: the zoo's values + Double DQN); eval every 5k
    steps, 10 greedy episodes; best.pt keeps the policy of the best of them."""
    result = tdrl.train("dqn", env="CartPole-v1", seed=seed, run_dir=tmp_path / "cp",
                        progress=False, verbose=False)
    assert result.config.double and result.summary["steps"] == 50_000
    assert result.summary["best_eval_return_mean"] == 500.0
    best = tdrl.evaluate(result.run_dir, episodes=10,
                         checkpoint_file=result.run_dir / "checkpoints" / "best.pt")
    assert best["return_mean"] == 500.0


def test_resume_without_saved_buffer_refills_before_updating(tmp_path):
    run = _train(tmp_path, "nobuf", total_steps=600, save_buffer=False, eval_episodes=0)
    assert run.summary["updates"] == 300
    resumed = tdrl.train(resume=run.run_dir, progress=False, verbose=False, total_steps=1_000)
    # steps 601..900 refill D (learning_starts = 300); updates resume once D holds that many
    # again (step 900), then one per step to 1,000
    assert resumed.summary["updates"] == 300 + 101


def test_best_evaluation_is_kept_as_best_pt(tmp_path):
    import csv

    run = _train(tmp_path, "best", total_steps=1_500, eval_every=500, eval_episodes=2)
    rows = list(csv.DictReader((run.run_dir / "metrics.csv").open()))
    evals = [(int(r["step"]), float(r["eval/return_mean"])) for r in rows if r.get("eval/return_mean")]
    best_step, best = max(evals, key=lambda e: (e[1], -e[0]))  # the first of equal bests
    assert run.summary["best_eval_return_mean"] == best
    assert run.summary["best_eval_step"] == best_step
    best_pt = run.run_dir / "checkpoints" / "best.pt"
    ev = tdrl.evaluate(run.run_dir, episodes=2, checkpoint_file=best_pt)
    assert ev["return_mean"] == best  # the same greedy episodes (same seeds) as that evaluation
    assert tdrl.evaluate(run.run_dir, episodes=2)["return_mean"] == evals[-1][1]  # latest = last
