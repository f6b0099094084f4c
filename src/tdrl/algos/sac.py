"""Soft Actor-Critic (Haarnoja et al. 2018a, 2018b), as the lecture's Algorithm 1.

    line 4   a ~ π_θ(·|s)
    policy   ã_θ(s, ξ) = tanh(μ_θ(s) + σ_θ(s) ⊙ ξ),  ξ ~ N(0, I)          (reparameterisation)
    line 12  y(r, s', d) = r + γ (1 − d) (min_{i=1,2} Q_φtarg,i(s', ã') − α log π_θ(ã'|s')),
             ã' ~ π_θ(·|s')
    line 13  ∇_φi 1/|B| Σ (Q_φi(s, a) − y(r, s', d))²                       for i = 1, 2
    line 14  ∇_θ 1/|B| Σ (min_{i=1,2} Q_φi(s, ã_θ(s)) − α log π_θ(ã_θ(s)|s))  (ascent)
    α step   J(α) = E_{a~π}[−α (log π_θ(a|s) + H̄)]      (Haarnoja et al. 2018b, eq. 18)
    line 15  φ_targ,i ← ρ φ_targ,i + (1 − ρ) φ_i                             for i = 1, 2

log π of the squashed Gaussian: with u = μ + σ ξ and a = tanh(u), the lecture's diagonal
Gaussian log-likelihood gives log N(u; μ, σ) = −½ Σ_i (ξ_i² + 2 log σ_i + log 2π); the change of
variables subtracts Σ_i log(1 − tanh² u_i), written 2 (log 2 − u − softplus(−2u)) so it stays
finite where tanh saturates (1 − tanh² u underflows to 0 in float32 for |u| ≳ 9).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from tdrl.config import ActorCriticConfig, run_defaults
from tdrl.envs.dict_obs import ObsKey
from tdrl.envs.spaces import Spaces
from tdrl.errors import ConfigError
from tdrl.evaluation import Policy
from tdrl.fast import adam, descend, maybe_compile
from tdrl.loops import multiseed
from tdrl.loops.actor_critic import learner_state, train_actor_critic
from tdrl.loops.offpolicy import tensor_policy
from tdrl.nets import (
    QEnsemble,
    StackedLinear,
    StackedMLP,
    StackedNets,
    StackedQEnsemble,
    dict_encoder,
    frozen_copy,
    linear,
    mlp,
    polyak_update,
    relu_inplace,
)
from tdrl.replay import Batch
from tdrl.run import Run

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # keeps σ_θ in [2e-9, 7.4]: no zero or exploding std
LOG_2PI = math.log(2.0 * math.pi)
LOG_2 = math.log(2.0)

# ---- the math ----------------------------------------------------------------------------


def gaussian_params(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """μ_θ(s) and log σ_θ(s) from the policy head's output (..., 2|A|), log σ clamped."""
    mu, log_std = out.chunk(2, dim=-1)
    return mu, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)


def squashed_gaussian(mu: torch.Tensor, log_std: torch.Tensor,
                      xi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """ã = tanh(μ + σ ⊙ ξ) and log π(ã|s); mu, log_std, xi: (..., B, |A|) → (..., B, |A|),
    (..., B)."""
    u = mu + log_std.exp() * xi  # reparameterised: differentiable in μ_θ and σ_θ
    # lecture's closed form with (u − μ)/σ = ξ
    logp_u = -0.5 * (xi.pow(2) + 2.0 * log_std + LOG_2PI).sum(dim=-1)
    # tanh correction log(1 − tanh² u) = 2 (log 2 − u − softplus(−2u)), stable for large |u|
    log_det = (2.0 * (LOG_2 - u - F.softplus(-2.0 * u))).sum(dim=-1)
    return torch.tanh(u), logp_u - log_det


def sac_target(rew: torch.Tensor, terminated: torch.Tensor, q_targ_next: torch.Tensor,
               logp_next: torch.Tensor, alpha: torch.Tensor, gamma: float) -> torch.Tensor:
    """Line 12: y = r + γ (1 − d) (min_i Q_φtarg,i(s', ã') − α log π_θ(ã'|s')).
    q_targ_next: (..., 2, B), the rest (..., B); d = terminated only (truncation bootstraps).
    A leading dimension is one agent per seed (`tdrl.loops.multiseed`); α is then (K,)."""
    y_soft = q_targ_next.min(dim=-2).values - alpha.unsqueeze(-1) * logp_next  # α per seed
    return rew + gamma * (1.0 - terminated) * y_soft


def q_loss(q: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Line 13 for i = 1, 2 at once: Σ_i 1/|B| Σ (Q_φi(s, a) − y)²; q: (..., 2, B), y: (..., B)
    → (...): one loss per seed, whose sum the optimiser descends (seeds share no parameter)."""
    return ((q - y.unsqueeze(-2)) ** 2).mean(dim=-1).sum(dim=-1)


def pi_loss(q_pi: torch.Tensor, logp: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """Line 14 as a loss: 1/|B| Σ (α log π_θ(ã|s) − min_i Q_φi(s, ã)); q_pi: (..., 2, B),
    logp: (..., B) → (...)."""
    return (alpha.unsqueeze(-1) * logp - q_pi.min(dim=-2).values).mean(dim=-1)


def alpha_loss(log_alpha: torch.Tensor, logp: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """J(α) = −α (log π + H̄), averaged over B: raises α while the entropy −log π is below H̄;
    logp: (..., B) → (...)."""
    return -(log_alpha.exp().unsqueeze(-1) * (logp.detach() + target_entropy)).mean(dim=-1)


# ---- the policy --------------------------------------------------------------------------


class SquashedGaussianActor(nn.Module):
    """π_θ(·|s): an MLP trunk with two heads, μ_θ(s) and log σ_θ(s), squashed by tanh."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...],
                 keys: tuple[ObsKey, ...] = ()):
        super().__init__()
        encoder = dict_encoder(keys)  # a packed Dict's image keys: a CNN each, then the MLP
        trunk = mlp([encoder.out_dim if encoder else obs_dim, *hidden], relu_inplace,
                    relu_inplace)  # type: ignore[arg-type]
        self.trunk = nn.Sequential(encoder, trunk) if encoder else trunk
        self.head = nn.Linear(hidden[-1], 2 * act_dim)  # [μ, log σ] in one matmul

    def gaussian(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """μ_θ(s) and log σ_θ(s): (B, |A|) each."""
        return gaussian_params(linear(self.trunk(obs), self.head))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Sampled ã_θ(s, ξ) and log π_θ(ã|s): (B, |A|), (B,)."""
        mu, log_std = self.gaussian(obs)
        return squashed_gaussian(mu, log_std, torch.randn_like(mu))

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        """tanh(μ_θ(s)): the deterministic action used for evaluation."""
        return torch.tanh(self.gaussian(obs)[0])


class StackedSquashedGaussianActor(nn.Module):
    """K seeds' π_θ as one module (`SquashedGaussianActor`'s names, a leading seed dimension on
    every parameter): (K, B, |S|) → μ_θ, log σ_θ: (K, B, |A|) each."""

    def __init__(self, actors: Sequence[SquashedGaussianActor]):
        super().__init__()
        self.trunk = StackedMLP([a.trunk for a in actors])
        self.head = StackedLinear([a.head for a in actors])

    def gaussian(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return gaussian_params(self.head(self.trunk(obs)))

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.gaussian(obs)[0])


# ---- config ------------------------------------------------------------------------------


@dataclass(frozen=True)
@run_defaults(env="Pendulum-v1")
class Config(ActorCriticConfig):
    alpha_lr: float = 3e-4
    """Adam step size for log α (when autotune_alpha)."""
    alpha: float = 0.2
    """Entropy coefficient α; with autotune_alpha, its initial value."""
    autotune_alpha: bool = True
    """Tune α by gradient descent on J(α) toward the target entropy H̄ (Haarnoja et al. 2018b)."""
    target_entropy: float | None = None
    """H̄ for autotune_alpha; null means −|A| (the paper's heuristic)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.alpha > 0:
            raise ConfigError(f"alpha must be > 0, got {self.alpha}; pass --alpha 0.2")
        if not self.alpha_lr > 0:
            raise ConfigError(f"alpha_lr must be > 0, got {self.alpha_lr}")


# ---- the agent ---------------------------------------------------------------------------


class SAC:
    """π_θ, Q_φ1, Q_φ2 (one ensemble), their targets, α and the optimisers.

    `tdrl.loops.multiseed` passes K seeds' networks stacked (`stacked`): every tensor then has a
    leading seed dimension, log α is (K,), ξ comes from one generator per seed (`randn_like`),
    and each loss is one value per seed whose sum is descended (seeds share no parameter)."""

    def __init__(self, cfg: Config, spaces: Spaces, device: torch.device | str = "cpu",
                 stacked: StackedNets | None = None):
        self.cfg = cfg
        if stacked is None:
            self.actor: Any = SquashedGaussianActor(spaces.obs_dim, spaces.act_dim,
                                                    cfg.actor_hidden, spaces.obs_keys).to(device)
            self.critic: Any = QEnsemble(2, spaces.obs_dim, spaces.act_dim,
                                         cfg.critic_hidden, spaces.obs_keys).to(device)
            log_alpha = torch.tensor(math.log(cfg.alpha), device=device)
            self.randn_like: Callable[[torch.Tensor], torch.Tensor] = torch.randn_like
        else:
            self.actor, self.critic, log_alpha, self.randn_like = stacked
        self.critic_targ = frozen_copy(self.critic)  # line 2: φ_targ,i ← φ_i (no policy target)
        self.actor_opt = adam(self.actor.parameters(), cfg.actor_lr)
        self.critic_opt = adam(self.critic.parameters(), cfg.critic_lr)
        # α = exp(log α) stays positive whatever step the optimiser takes
        self.log_alpha = log_alpha.requires_grad_(cfg.autotune_alpha)
        self.alpha_opt = adam([self.log_alpha], cfg.alpha_lr) if cfg.autotune_alpha else None
        self.target_entropy = (-float(spaces.act_dim) if cfg.target_entropy is None
                               else cfg.target_entropy)
        self._q_loss = maybe_compile(self.compute_q_loss, cfg.compile)
        self._pi_loss = maybe_compile(self.compute_pi_loss, cfg.compile)

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """ã_θ(s, ξ), ξ ~ N(0, I), and log π_θ(ã|s): (B, |A|), (B,)."""
        mu, log_std = self.actor.gaussian(obs)
        return squashed_gaussian(mu, log_std, self.randn_like(mu))

    def explore(self, obs: torch.Tensor) -> torch.Tensor:
        """Line 4: a ~ π_θ(·|s)."""
        return self.sample(obs)[0]

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor.mean_action(obs)

    def compute_q_loss(self, b: Batch, alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():  # y is a fixed regression target; ã' is a fresh sample from π_θ
            a2, logp_a2 = self.sample(b.next_obs)
            y = sac_target(b.rew, b.terminated, self.critic_targ(b.next_obs, a2), logp_a2, alpha,
                           self.cfg.gamma)
        q = self.critic(b.obs, b.act)  # (2, B): both critics in one batched call
        return q_loss(q, y), q.detach()

    def compute_pi_loss(self, obs: torch.Tensor,
                        alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a, logp = self.sample(obs)  # ã_θ(s) by the reparameterisation trick
        return pi_loss(self.critic(obs, a), logp, alpha), logp

    @property
    def alpha(self) -> torch.Tensor:
        """α = exp(log α), detached: reading it costs no host sync."""
        return self.log_alpha.detach().exp()

    def q_step(self, b: Batch) -> dict[str, torch.Tensor]:
        """Lines 12–13: soft clipped double-Q target, one descent step for both critics."""
        loss_q, q = self._q_loss(b, self.alpha)
        descend(self.critic_opt, loss_q.sum())
        return {"loss/q": loss_q.detach(), "debug/q1_mean": q[..., 0, :].mean(dim=-1)}

    def pi_step(self, obs: torch.Tensor) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Line 14: one ascent step on min_i Q_φi(s, ã) − α log π(ã|s) (touches only θ);
        also returns log π(ã|s) of these samples for the α step."""
        # freeze Q_φ so the policy step computes (and changes) no critic gradient
        self.critic.requires_grad_(False)
        loss_pi, logp = self._pi_loss(obs, self.alpha)
        descend(self.actor_opt, loss_pi.sum())
        self.critic.requires_grad_(True)
        logp = logp.detach()
        return {"loss/pi": loss_pi.detach(), "train/entropy": -logp.mean(dim=-1)}, logp

    def alpha_step(self, logp: torch.Tensor) -> dict[str, torch.Tensor]:
        """One descent step on J(α) toward the target entropy H̄ (touches only log α)."""
        assert self.alpha_opt is not None
        loss_alpha = alpha_loss(self.log_alpha, logp, self.target_entropy)
        descend(self.alpha_opt, loss_alpha.sum())
        return {"loss/alpha": loss_alpha.detach()}

    def update(self, b: Batch) -> dict[str, torch.Tensor]:
        """Lines 12–15 in the lecture's order on one sampled batch B, plus the α step."""
        info = {"train/alpha": self.alpha} | self.q_step(b)
        pi_info, logp = self.pi_step(b.obs)
        info |= pi_info
        if self.alpha_opt is not None:  # on the same samples ã_θ(s) as the policy step
            info |= self.alpha_step(logp)
        # line 15: Polyak-average the target critics
        polyak_update(self.critic_targ, self.critic, self.cfg.rho)
        return info

    def state_dict(self) -> dict[str, Any]:
        state = {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                 "critic_targ": self.critic_targ.state_dict(),
                 "actor_opt": self.actor_opt.state_dict(),
                 "critic_opt": self.critic_opt.state_dict(),
                 "log_alpha": self.log_alpha.detach().clone()}
        if self.alpha_opt is not None:
            state["alpha_opt"] = self.alpha_opt.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in ("actor", "critic", "critic_targ", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        if self.alpha_opt is not None:
            self.alpha_opt.load_state_dict(state["alpha_opt"])


def train(cfg: Config, run: Run) -> dict[str, Any]:
    return train_actor_critic(cfg, run, lambda spaces, device: SAC(cfg, spaces, device))


def stack_seeds(learners: Sequence[SAC], spaces: Spaces,
                randn_like: Callable[[torch.Tensor], torch.Tensor]) -> SAC:
    """One SAC over K seeds' agents (`tdrl.loops.multiseed`), their networks and log α stacked."""
    nets = StackedNets(StackedSquashedGaussianActor([a.actor for a in learners]),
                       StackedQEnsemble([a.critic for a in learners]),
                       torch.stack([a.log_alpha.detach() for a in learners]), randn_like)
    return SAC(learners[0].cfg, spaces, learners[0].log_alpha.device, stacked=nets)


def train_seeds(cfgs: Sequence[Config], runs: Sequence[Run], group_dir: Path) -> list[dict[str, Any]]:
    """`tdrl train sac --seeds 0-7`: the seeds in one process, networks stacked."""
    return multiseed.train_seeds(cfgs, runs, group_dir,
                                 lambda cfg: lambda spaces, device: SAC(cfg, spaces, device),
                                 stack_seeds, cfgs[0].update_every)


def load_policy(payload: dict[str, Any], device: str = "cpu") -> Policy:
    """tanh(μ_θ(s)) (deterministic=False: ã ~ π_θ(·|s)), rescaled to the env's action bounds."""
    cfg = payload["config"]
    state, spaces = learner_state(payload)
    actor = SquashedGaussianActor(spaces.obs_dim, spaces.act_dim, tuple(cfg["actor_hidden"]),
                                  spaces.obs_keys)
    actor.load_state_dict(state["actor"])
    actor = actor.to(device).eval()
    return tensor_policy(actor.mean_action, spaces, device, sample=lambda obs: actor(obs)[0])
