"""The policy-gradient math against hand-computed values and closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tdrl.algos import ppo, vpg
from tdrl.envs.spaces import check_spaces
from tdrl.envs.vector import make_vec_env
from tdrl.loops.onpolicy import Collector
from tdrl.onpolicy import (
    CategoricalPolicy,
    GaussianPolicy,
    diag_gaussian_log_prob,
    episode_return,
    gae,
    next_state_values,
    reward_to_go,
)
from test_pg_envs import TwoArmedBandit, register


def space_info(obs_space, act_space, env_id):  # type: ignore[no-untyped-def]
    return check_spaces(obs_space, act_space, "vpg", env_id, actions="either")


register()


def t(rows: list[list[float]]) -> torch.Tensor:
    return torch.tensor(rows, dtype=torch.float32)


# two sub-envs, five steps: column 0 has episode ends at t=1 and t=4 (a termination and a
# truncation), column 1 one at t=2 and a tail cut by the rollout's end
REW = t([[1, 1], [2, 1], [3, 1], [4, 1], [5, 1]])
END = t([[0, 0], [1, 0], [0, 1], [0, 0], [1, 0]])


def test_reward_to_go_by_hand() -> None:
    # γ = 0.5, column 0: t4 = 5, t3 = 4 + 2.5, t2 = 3 + 3.25, t1 = 2 (ends), t0 = 1 + 1
    expected = t([[2, 1.75], [2, 1.5], [6.25, 1], [6.5, 1.5], [5, 1]])
    torch.testing.assert_close(reward_to_go(REW, END, 0.5), expected)
    # γ = 1: the lecture's undiscounted Σ_{t' ≥ t} r_t'
    torch.testing.assert_close(reward_to_go(REW, END, 1.0)[:, 0], torch.tensor([3., 2, 12, 9, 5]))


def test_episode_return_broadcasts_R_tau_over_each_episode() -> None:
    expected = t([[2, 1.75], [2, 1.75], [6.25, 1.75], [6.25, 1.5], [6.25, 1.5]])
    torch.testing.assert_close(episode_return(REW, END, 0.5), expected)


def test_gae_by_hand_with_termination_and_truncation_inside_the_rollout() -> None:
    values = t([[1], [2], [3], [4]])
    rew = t([[1], [1], [1], [1]])
    terminated = t([[0], [1], [0], [0]])
    truncated = t([[0], [0], [1], [0]])
    final_values = t([[0], [0], [10], [0]])  # V(true final obs) of the truncated episode
    last_values = torch.tensor([5.0])  # V(s_T) of the obs after the rollout
    next_v = next_state_values(values, last_values, terminated, truncated, final_values)
    torch.testing.assert_close(next_v, t([[2], [0], [10], [5]]))
    end = torch.maximum(terminated, truncated)
    # δ = r + 0.9 V' − V = [1.8, −1, 7, 1.5]; Â3 = 1.5, Â2 = 7, Â1 = −1, Â0 = 1.8 + 0.45·(−1)
    torch.testing.assert_close(gae(rew, values, next_v, end, 0.9, 0.5),
                               t([[1.35], [-1], [7], [1.5]]))
    # λ = 1: Monte-Carlo advantage Â0 = r0 + γ r1 − V0 = 0.9; λ = 0: the TD error δ
    torch.testing.assert_close(gae(rew, values, next_v, end, 0.9, 1.0)[0], torch.tensor([0.9]))
    torch.testing.assert_close(gae(rew, values, next_v, end, 0.9, 0.0),
                               t([[1.8], [-1], [7], [1.5]]))


def test_gaussian_log_prob_matches_closed_form() -> None:
    gen = torch.Generator().manual_seed(0)
    mu, act = torch.randn(5, 3, generator=gen), torch.randn(5, 3, generator=gen)
    log_std = torch.tensor([-0.5, 0.0, 0.7])
    sigma = np.exp(log_std.numpy())
    # product of 1-D densities exp(−(a−μ)²/2σ²)/(σ√(2π)), computed in float64 NumPy
    density = np.prod(np.exp(-(act.numpy() - mu.numpy()) ** 2 / (2 * sigma**2))
                      / (sigma * math.sqrt(2 * math.pi)), axis=1)
    torch.testing.assert_close(diag_gaussian_log_prob(act, mu, log_std),
                               torch.from_numpy(np.log(density)).float())
    policy = GaussianPolicy(2, 3, (), "tanh")
    with torch.no_grad():
        policy.log_std.copy_(log_std)
    obs = torch.randn(5, 2, generator=gen)
    logp, entropy = policy.log_prob_entropy(obs, act)
    reference = torch.distributions.Normal(policy(obs), log_std.exp())
    torch.testing.assert_close(logp, reference.log_prob(act).sum(-1))
    torch.testing.assert_close(entropy, reference.entropy().sum(-1))


def test_categorical_log_prob_and_entropy() -> None:
    policy = CategoricalPolicy(1, 3, (), "tanh")
    with torch.no_grad():
        policy.logits_net[0].weight.zero_()
        policy.logits_net[0].bias.copy_(torch.log(torch.tensor([0.2, 0.3, 0.5])))
    obs, act = torch.ones(3, 1), torch.tensor([0, 1, 2])
    logp, entropy = policy.log_prob_entropy(obs, act)
    torch.testing.assert_close(logp, torch.log(torch.tensor([0.2, 0.3, 0.5])))
    h = -(0.2 * math.log(0.2) + 0.3 * math.log(0.3) + 0.5 * math.log(0.5))
    torch.testing.assert_close(entropy, torch.full((3,), h))


def test_categorical_sampling_frequencies_match_probabilities() -> None:
    policy = CategoricalPolicy(1, 3, (), "tanh")
    probs = torch.tensor([0.2, 0.3, 0.5])
    with torch.no_grad():
        policy.logits_net[0].weight.zero_()
        policy.logits_net[0].bias.copy_(probs.log())
    act, logp = policy.sample(torch.ones(40_000, 1), torch.Generator().manual_seed(0))
    freq = torch.bincount(act, minlength=3).float() / len(act)
    assert (freq - probs).abs().max() < 0.01  # 4 standard errors ≈ 0.01
    torch.testing.assert_close(logp, probs.log()[act])


@pytest.mark.parametrize("estimator", ["return", "reward_to_go", "advantage"])
def test_estimator_is_unbiased_on_a_two_armed_bandit(estimator: str) -> None:
    """E[ĝ] = ∇_θ J with J = Σ_a π_a μ_a, so ∇_logits J = π ⊙ (μ − J) (softmax policy)."""
    pi = torch.tensor([0.7, 0.3])
    means = torch.tensor(TwoArmedBandit.MEANS)
    analytic = pi * (means - (pi * means).sum())  # [−0.21, 0.21]
    envs = make_vec_env("pgtest/Bandit-v0", 64)
    info = space_info(envs.single_observation_space, envs.single_action_space, "bandit")
    policy = CategoricalPolicy(1, 2, (), "tanh")
    with torch.no_grad():
        policy.logits_net[0].weight.zero_()
        policy.logits_net[0].bias.copy_(pi.log())
    baseline = torch.nn.Linear(1, 1)  # any action-independent V keeps ĝ unbiased
    with torch.no_grad():
        baseline.weight.zero_()
        baseline.bias.fill_(1.5)
    critic = baseline if estimator == "advantage" else None
    cfg = vpg.Config(estimator=estimator, gamma=1.0, gae_lambda=1.0)  # type: ignore[arg-type]
    collector = Collector(envs, info, 0, False, False, 1.0)
    gen = torch.Generator().manual_seed(1)
    grads, plain = [], []
    for batch in range(150):
        collector.reset(batch)
        ro = collector.collect(policy, critic, 4, gen, complete_episodes=estimator != "advantage")
        psi, _ = vpg.estimate_psi(ro, cfg.estimator, cfg.gamma, cfg.gae_lambda)
        logp, _ = policy.log_prob_entropy(ro.obs.flatten(0, 1), ro.act.flatten())
        policy.zero_grad()
        vpg.policy_gradient_loss(logp, psi.flatten()).backward(retain_graph=True)
        grads.append(-policy.logits_net[0].bias.grad.clone())  # ĝ = −∇ loss
        policy.zero_grad()  # the same batch with Ψ = R(τ), to compare variances
        vpg.policy_gradient_loss(logp, ro.rew.flatten()).backward()
        plain.append(-policy.logits_net[0].bias.grad.clone())
    g = torch.stack(grads)  # (batches, 2), each a mean over 256 episodes
    stderr = g.std(0) / math.sqrt(len(g))
    assert ((g.mean(0) - analytic).abs() < 4 * stderr).all(), (g.mean(0), analytic, stderr)
    assert (stderr < 0.01).all()  # the test has power: a wrong sign is 40 stderr away
    if estimator == "advantage":
        # the baseline 1.5 ≈ J = 1.3 cuts E[Ψ²] from ≈ 2.9 to ≈ 1.25: gradient std ≈ 1.5× lower
        assert (g.std(0) < 0.8 * torch.stack(plain).std(0)).all()


def test_clipped_surrogate_by_hand() -> None:
    # ratios exp(logp − logp_old) = [1.5, 0.5, 1.1, 0.7], ε = 0.2
    logp_old = torch.zeros(4)
    logp = torch.log(torch.tensor([1.5, 0.5, 1.1, 0.7]))
    adv = torch.tensor([1.0, 1.0, -2.0, -1.0])
    # min(ρÂ, clip(ρ)Â): [min(1.5, 1.2), min(0.5, 0.8), min(−2.2, −2.2), min(−0.7, −0.8)]
    #                  = [1.2, 0.5, −2.2, −0.8]; loss = −mean = 1.3 / 4
    loss = ppo.clipped_surrogate_loss(logp, logp_old, adv, 0.2)
    torch.testing.assert_close(loss, torch.tensor(0.325))
    # gradient flows only where the unclipped term is the minimum: samples 1 and 2
    logp = logp.clone().requires_grad_(True)
    ppo.clipped_surrogate_loss(logp, logp_old, adv, 0.2).backward()
    torch.testing.assert_close(logp.grad, torch.tensor([0.0, -0.5, 2.2, 0.0]) / 4)


def test_value_loss_clipping_by_hand() -> None:
    v, v_old, ret = torch.tensor([2.0, 0.0]), torch.tensor([1.0, 1.0]), torch.tensor([3.0, 0.0])
    # unclipped: mean([1, 0]) = 0.5; clipped V = [1.2, 0.8]: errors [3.24, 0.64], both larger
    # than the unclipped [1, 0], so max per sample = [3.24, 0.64] -> mean = 1.94
    torch.testing.assert_close(ppo.value_loss(v, v_old, ret, None), torch.tensor(0.5))
    torch.testing.assert_close(ppo.value_loss(v, v_old, ret, 0.2), torch.tensor(1.94))


def test_ppo_loss_combines_the_terms_of_eq_9() -> None:
    policy, value = CategoricalPolicy(2, 3, (8,), "tanh"), torch.nn.Linear(2, 1)
    gen = torch.Generator().manual_seed(0)
    obs, act = torch.randn(6, 2, generator=gen), torch.tensor([0, 1, 2, 0, 1, 2])
    logp_old, adv = torch.randn(6, generator=gen) - 1.0, torch.randn(6, generator=gen)
    ret, v_old = torch.randn(6, generator=gen), torch.randn(6, generator=gen)
    for ent_coef in (0.0, 0.1):
        cfg = ppo.Config(vf_coef=0.7, ent_coef=ent_coef, normalize_advantage=False)
        loss, info = ppo.ppo_loss(cfg, policy, value, obs, act, logp_old, adv, ret, v_old, 0.2)
        logp, entropy = policy.log_prob_entropy(obs, act)
        expected = (ppo.clipped_surrogate_loss(logp, logp_old, adv, 0.2)
                    + 0.7 * ppo.value_loss(value(obs).squeeze(-1), v_old, ret, None)
                    - ent_coef * entropy.mean())
        torch.testing.assert_close(loss, expected)
        torch.testing.assert_close(info["train/entropy"], entropy.mean().detach())
