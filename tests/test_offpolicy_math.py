"""The math of DDPG, TD3 and SAC against hand-computed numbers and closed forms."""

from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import Normal, TanhTransform, TransformedDistribution

from tdrl.algos import ddpg, sac, td3
from tdrl.envs.spaces import Spaces
from tdrl.nets import QEnsemble, mlp, polyak_update
from tdrl.replay import Batch

GAMMA = 0.9
# three transitions: ordinary, terminal (d = 1: no bootstrap), truncated (time limit: d = 0,
# so it bootstraps from the true final observation like the ordinary one)
REW = torch.tensor([1.0, 2.0, -1.0])
TERMINATED = torch.tensor([0.0, 1.0, 0.0])


def test_ddpg_target_hand_computed() -> None:
    q_targ_next = torch.tensor([3.0, 5.0, -2.0])
    y = ddpg.ddpg_target(REW, TERMINATED, q_targ_next, GAMMA)
    # 1 + 0.9·3 = 3.7;  terminal: 2;  truncated: −1 + 0.9·(−2) = −2.8
    torch.testing.assert_close(y, torch.tensor([3.7, 2.0, -2.8]))


def test_td3_target_takes_min_of_target_critics() -> None:
    q_targ_next = torch.tensor([[3.0, 5.0, -2.0],
                                [4.0, 1.0, -3.0]])  # (2, B)
    y = td3.td3_target(REW, TERMINATED, q_targ_next, GAMMA)
    # min = [3, 1, −3]: 1 + 2.7 = 3.7;  2;  −1 − 2.7 = −3.7
    torch.testing.assert_close(y, torch.tensor([3.7, 2.0, -3.7]))


def test_td3_target_action_smoothing_clips_noise_then_action() -> None:
    mu = torch.tensor([[0.0], [0.9], [-0.2]])
    eps = torch.tensor([[0.8], [0.3], [-0.1]])
    a2 = td3.smoothed_target_action(mu, eps, noise_clip=0.5)
    # 0 + clip(0.8) = 0.5;  0.9 + 0.3 = 1.2 → 1;  −0.2 − 0.1 = −0.3
    torch.testing.assert_close(a2, torch.tensor([[0.5], [1.0], [-0.3]]))


def test_sac_target_hand_computed() -> None:
    q_targ_next = torch.tensor([[3.0, 5.0, -2.0],
                                [4.0, 1.0, -3.0]])
    logp_next = torch.tensor([-1.0, 0.5, 2.0])
    y = sac.sac_target(REW, TERMINATED, q_targ_next, logp_next, torch.tensor(0.5), GAMMA)
    # 1 + 0.9 (3 + 0.5) = 4.15;  terminal 2;  −1 + 0.9 (−3 − 1) = −4.6
    torch.testing.assert_close(y, torch.tensor([4.15, 2.0, -4.6]))


def test_critic_losses_are_mean_squared_bellman_errors() -> None:
    y = torch.tensor([1.0, 2.0])
    assert ddpg.q_loss(torch.tensor([2.0, 0.0]), y).item() == pytest.approx((1 + 4) / 2)
    q = torch.tensor([[2.0, 0.0], [1.0, 3.0]])
    # Σ_i mean_B: (1 + 4)/2 + (0 + 1)/2 = 3
    assert td3.q_loss(q, y).item() == pytest.approx(3.0)
    assert sac.q_loss(q, y).item() == pytest.approx(3.0)


def test_sac_pi_loss_uses_min_q_and_alpha() -> None:
    q_pi = torch.tensor([[1.0, 4.0], [2.0, 3.0]])
    logp = torch.tensor([-1.0, 1.0])
    # mean(0.5·(−1) − 1, 0.5·1 − 3) = mean(−1.5, −2.5) = −2
    assert sac.pi_loss(q_pi, logp, torch.tensor(0.5)).item() == pytest.approx(-2.0)


def _tanh_gaussian_inputs() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    mu = torch.randn(64, 3, generator=g) * 0.5
    log_std = torch.rand(64, 3, generator=g) * 1.5 - 1.5
    xi = torch.randn(64, 3, generator=g)
    return mu, log_std, xi


def test_squashed_gaussian_logp_equals_closed_form_plus_tanh_correction() -> None:
    mu, log_std, xi = _tanh_gaussian_inputs()
    a, logp = sac.squashed_gaussian(mu, log_std, xi)
    mu64, std64 = mu.double(), log_std.double().exp()
    u = mu64 + std64 * xi.double()
    k = mu.shape[-1]
    # lecture: log π = −½ (Σ ((a_i − μ_i)²/σ_i² + 2 log σ_i) + k log 2π), for the Gaussian u
    z2 = ((u - mu64) / std64) ** 2
    gauss = -0.5 * ((z2 + 2 * std64.log()).sum(-1) + k * math.log(2 * math.pi))
    closed = gauss - torch.log(1 - torch.tanh(u) ** 2).sum(-1)  # change of variables a = tanh u
    torch.testing.assert_close(a.double(), torch.tanh(u), atol=1e-6, rtol=0)
    torch.testing.assert_close(logp.double(), closed, atol=1e-4, rtol=0)


def test_squashed_gaussian_logp_matches_torch_transformed_distribution() -> None:
    mu, log_std, xi = _tanh_gaussian_inputs()
    a, logp = sac.squashed_gaussian(mu, log_std, xi)
    inside = (a.abs() < 0.99).all(dim=-1)  # away from the bounds, where atanh(a) is accurate
    assert inside.sum() > 40
    dist = TransformedDistribution(Normal(mu, log_std.exp()), [TanhTransform()])
    expected = dist.log_prob(a).sum(-1)
    torch.testing.assert_close(logp[inside], expected[inside], atol=1e-5, rtol=0)


def test_squashed_gaussian_logp_stays_finite_when_tanh_saturates() -> None:
    mu = torch.tensor([[12.0, -15.0]])
    a, logp = sac.squashed_gaussian(mu, torch.zeros(1, 2), torch.zeros(1, 2))
    assert torch.isfinite(logp).all()  # the naive log(1 − tanh²) is −inf here
    assert a.abs().max() == 1.0


def test_q_ensemble_members_are_independent_mlps() -> None:
    torch.manual_seed(0)
    ens = QEnsemble(2, obs_dim=3, act_dim=2, hidden=(8, 8))
    obs, act = torch.randn(5, 3), torch.randn(5, 2)
    q = ens(obs, act)
    assert q.shape == (2, 5)
    for i in range(2):  # the same weights in nn.Linear layout give the same numbers
        net = mlp([5, 8, 8, 1])
        with torch.no_grad():
            for layer, w, b in zip(net[::2], ens.weights, ens.biases, strict=True):
                layer.weight.copy_(w[i].T)
                layer.bias.copy_(b[i, 0])
        torch.testing.assert_close(q[i], net(torch.cat([obs, act], -1)).squeeze(-1))
        torch.testing.assert_close(ens(obs, act, member=i)[0], q[i])
    q[0].sum().backward()  # member 0's loss gives member 1 no gradient
    assert all(w.grad[1].abs().max() == 0 for w in ens.weights)


def test_polyak_update_matches_formula() -> None:
    torch.manual_seed(0)
    online, target = mlp([3, 4, 1]), mlp([3, 4, 1])
    before = [p.clone() for p in target.parameters()]
    polyak_update(target, online, rho=0.9)
    for new, old, phi in zip(target.parameters(), before, online.parameters(), strict=True):
        torch.testing.assert_close(new, 0.9 * old + 0.1 * phi)


# ---- the agents' update steps -------------------------------------------------------------

SPACES = Spaces(obs_shape=(3,), act_low=(-1.0, -1.0), act_high=(1.0, 1.0))
SMALL = {"actor_hidden": (16, 16), "critic_hidden": (16, 16), "batch_size": 8}


def _batch() -> Batch:
    g = torch.Generator().manual_seed(1)
    return Batch(obs=torch.randn(8, 3, generator=g), act=torch.rand(8, 2, generator=g) * 2 - 1,
                 rew=torch.randn(8, generator=g), next_obs=torch.randn(8, 3, generator=g),
                 terminated=(torch.rand(8, generator=g) < 0.3).float())


def _agent(name: str, **kw: object):
    torch.manual_seed(0)
    mod, cls = {"ddpg": (ddpg, ddpg.DDPG), "td3": (td3, td3.TD3), "sac": (sac, sac.SAC)}[name]
    return cls(mod.Config(**SMALL, **kw), SPACES)


def _params(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def _same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("name", ["ddpg", "td3", "sac"])
def test_actor_step_changes_no_critic_and_critic_step_no_actor(name: str) -> None:
    agent, b = _agent(name), _batch()
    actor0, critic0 = _params(agent.actor), _params(agent.critic)
    agent.q_step(b)
    assert _same(_params(agent.actor), actor0), "critic step moved the actor"
    assert all(p.grad is None for p in agent.actor.parameters())
    assert not _same(_params(agent.critic), critic0)

    critic1 = _params(agent.critic)
    for p in agent.critic.parameters():
        p.grad = None
    agent.pi_step(b.obs)
    assert _same(_params(agent.critic), critic1), "actor step moved the critic"
    assert all(p.grad is None for p in agent.critic.parameters()), "actor step made critic grads"
    assert all(p.requires_grad for p in agent.critic.parameters()), "critic left frozen"
    assert not _same(_params(agent.actor), actor0)


@pytest.mark.parametrize("name", ["ddpg", "td3", "sac"])
def test_update_moves_targets_by_polyak_after_the_steps(name: str) -> None:
    agent, b = _agent(name, rho=0.8, **({"policy_delay": 1} if name == "td3" else {})), _batch()
    targ0 = _params(agent.critic_targ)
    agent.update(b)
    for new, old, phi in zip(agent.critic_targ.parameters(), targ0, agent.critic.parameters(),
                             strict=True):  # line 15 uses the freshly updated φ
        torch.testing.assert_close(new, 0.8 * old + 0.2 * phi)


def test_td3_delays_policy_and_target_updates() -> None:
    agent, b = _agent("td3", policy_delay=2), _batch()
    actor0, targ0, critic0 = _params(agent.actor), _params(agent.critic_targ), _params(agent.critic)
    info = agent.update(b)
    assert "loss/pi" not in info
    assert _same(_params(agent.actor), actor0) and _same(_params(agent.critic_targ), targ0)
    assert not _same(_params(agent.critic), critic0)
    info = agent.update(b)
    assert "loss/pi" in info
    assert not _same(_params(agent.actor), actor0) and not _same(_params(agent.critic_targ), targ0)


def test_target_networks_start_equal_to_online() -> None:
    for name in ("ddpg", "td3", "sac"):
        agent = _agent(name)
        assert _same(_params(agent.critic_targ), _params(agent.critic))
        assert all(not p.requires_grad for p in agent.critic_targ.parameters())
        if name != "sac":
            assert _same(_params(agent.actor_targ), _params(agent.actor))


def test_sac_default_target_entropy_is_minus_action_dim() -> None:
    assert _agent("sac").target_entropy == -2.0
    assert _agent("sac", target_entropy=-0.5).target_entropy == -0.5


def test_alpha_loss_gradient_sign() -> None:
    log_alpha = torch.tensor(0.0, requires_grad=True)
    # entropy −log π = 3 above the target H̄ = −2 → descending J(α) lowers α
    sac.alpha_loss(log_alpha, torch.full((4,), -3.0), target_entropy=-2.0).backward()
    assert log_alpha.grad > 0
    log_alpha.grad = None
    sac.alpha_loss(log_alpha, torch.full((4,), 4.0), target_entropy=-2.0).backward()
    assert log_alpha.grad < 0


def test_alpha_tuning_drives_policy_entropy_to_target() -> None:
    """A state-free 1-D squashed Gaussian maximising −c a² − α log π: with α tuned by J(α) the
    entropy settles at H̄ (with α fixed it would settle wherever c and α put it)."""
    torch.manual_seed(0)
    mu = torch.zeros(1, requires_grad=True)
    log_std = torch.full((1,), -2.0, requires_grad=True)
    log_alpha = torch.tensor(0.0, requires_grad=True)
    opt = torch.optim.Adam([mu, log_std], lr=0.02)
    opt_alpha = torch.optim.Adam([log_alpha], lr=0.02)
    target = -1.0
    for _ in range(1_500):
        xi = torch.randn(256, 1)
        a, logp = sac.squashed_gaussian(mu.expand(256, 1), log_std.expand(256, 1), xi)
        q_pi = (-4.0 * a.pow(2)).squeeze(-1).expand(2, 256)  # both "critics" agree
        loss = sac.pi_loss(q_pi, logp, log_alpha.detach().exp())
        opt.zero_grad()
        loss.backward()
        opt.step()
        opt_alpha.zero_grad()
        sac.alpha_loss(log_alpha, logp, target).backward()
        opt_alpha.step()
    with torch.no_grad():
        _, logp = sac.squashed_gaussian(mu.expand(20_000, 1), log_std.expand(20_000, 1),
                                        torch.randn(20_000, 1))
    assert -logp.mean().item() == pytest.approx(target, abs=0.1)
