"""Twin Delayed DDPG (Fujimoto, van Hoof & Meger 2018), DDPG's Algorithm 1 plus three tricks.

    line 4   a = clip(μ_θ(s) + ε, a_Low, a_High),  ε ~ N(0, σ)
    trick 3  a'(s') = clip(μ_θtarg(s') + clip(ε, −c, c), a_Low, a_High),  ε ~ N(0, σ̃)
    trick 1  y(r, s', d) = r + γ (1 − d) min_{i=1,2} Q_φi,targ(s', a'(s'))
    line 13  ∇_φi 1/|B| Σ (Q_φi(s, a) − y(r, s', d))²        for i = 1, 2
    trick 2  every `policy_delay` critic steps only:
    line 14    ∇_θ 1/|B| Σ Q_φ1(s, μ_θ(s))                    (ascent, on the first critic)
    line 15    φ_i,targ ← ρ φ_i,targ + (1 − ρ) φ_i,   θ_targ ← ρ θ_targ + (1 − ρ) θ

Actions live in [-1, 1]; noise scales σ, σ̃ and c are in units of half the action range
(Fujimoto et al.'s `· max_action`). Both critics are one `QEnsemble`: one call evaluates both.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from tdrl.config import ActorCriticConfig, run_defaults
from tdrl.envs.spaces import Spaces
from tdrl.errors import ConfigError
from tdrl.fast import adam, descend, maybe_compile
from tdrl.loops import multiseed
from tdrl.loops.actor_critic import deterministic_actor_policy, train_actor_critic
from tdrl.nets import (
    QEnsemble,
    StackedNets,
    deterministic_actor,
    frozen_copy,
    polyak_update,
)
from tdrl.replay import Batch
from tdrl.run import Run

# ---- the math ----------------------------------------------------------------------------


def smoothed_target_action(mu_targ_next: torch.Tensor, eps: torch.Tensor,
                           noise_clip: float) -> torch.Tensor:
    """Trick 3: a'(s') = clip(μ_θtarg(s') + clip(ε, −c, c), −1, 1); all (B, |A|)."""
    return (mu_targ_next + eps.clamp(-noise_clip, noise_clip)).clamp(-1.0, 1.0)


def td3_target(rew: torch.Tensor, terminated: torch.Tensor, q_targ_next: torch.Tensor,
               gamma: float) -> torch.Tensor:
    """Trick 1: y = r + γ (1 − d) min_i Q_φi,targ(s', a'(s')); q_targ_next: (..., 2, B) → y:
    (..., B), a leading dimension being one agent per seed (`tdrl.loops.multiseed`).
    d = terminated only: a truncated episode still bootstraps from its true final s'."""
    return rew + gamma * (1.0 - terminated) * q_targ_next.min(dim=-2).values


def q_loss(q: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Line 13 for i = 1, 2 at once: Σ_i 1/|B| Σ (Q_φi(s, a) − y)²; q: (..., 2, B), y: (..., B)
    → (...), one loss per seed. The critics (and seeds) share no parameter, so the sum gives
    each its own MSBE gradient."""
    return ((q - y.unsqueeze(-2)) ** 2).mean(dim=-1).sum(dim=-1)


def pi_loss(q1_pi: torch.Tensor) -> torch.Tensor:
    """Line 14 as a loss: −1/|B| Σ Q_φ1(s, μ_θ(s)); q1_pi: (..., B) → (...)."""
    return -q1_pi.mean(dim=-1)


# ---- config ------------------------------------------------------------------------------


@dataclass(frozen=True)
@run_defaults(env="Pendulum-v1", learning_starts=25_000)
class Config(ActorCriticConfig):
    action_noise: float = 0.1
    """σ of the Gaussian exploration noise (line 4), in units of half the action range."""
    target_noise: float = 0.2
    """σ̃ of the target policy smoothing noise (trick 3)."""
    noise_clip: float = 0.5
    """c: the smoothing noise is clipped to [−c, c] (trick 3)."""
    policy_delay: int = 2
    """Critic steps per policy and target update (trick 2)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("action_noise", "target_noise", "noise_clip"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.policy_delay < 1:
            raise ConfigError(f"policy_delay must be >= 1, got {self.policy_delay}; "
                              f"pass --policy-delay 2")


# ---- the agent ---------------------------------------------------------------------------


class TD3:
    """μ_θ, Q_φ1, Q_φ2 (one ensemble), their targets and optimisers; `update` is one critic
    step and, every `policy_delay` calls, one policy step and the target updates.

    `tdrl.loops.multiseed` passes K seeds' networks stacked (`stacked`): every tensor then has a
    leading seed dimension, ε comes from one generator per seed (`randn_like`), and each loss is
    one value per seed whose sum is descended (seeds share no parameter)."""

    def __init__(self, cfg: Config, spaces: Spaces, device: torch.device | str = "cpu",
                 stacked: StackedNets | None = None):
        self.cfg = cfg
        if stacked is None:
            self.actor: Any = deterministic_actor(spaces.obs_dim, spaces.act_dim,
                                                  cfg.actor_hidden, spaces.obs_keys).to(device)
            self.critic: Any = QEnsemble(2, spaces.obs_dim, spaces.act_dim,
                                         cfg.critic_hidden, spaces.obs_keys).to(device)
            self.randn_like: Callable[[torch.Tensor], torch.Tensor] = torch.randn_like
        else:
            self.actor, self.critic, _, self.randn_like = stacked
        self.actor_targ = frozen_copy(self.actor)  # line 2: θ_targ ← θ, φ_i,targ ← φ_i
        self.critic_targ = frozen_copy(self.critic)
        self.actor_opt = adam(self.actor.parameters(), cfg.actor_lr)
        self.critic_opt = adam(self.critic.parameters(), cfg.critic_lr)
        self.n_critic_steps = 0  # counts line-13 steps for the delay (trick 2)
        self._q_loss = maybe_compile(self.compute_q_loss, cfg.compile)
        self._pi_loss = maybe_compile(self.compute_pi_loss, cfg.compile)

    def explore(self, obs: torch.Tensor) -> torch.Tensor:
        """Line 4: a = clip(μ_θ(s) + ε, −1, 1), ε ~ N(0, σ)."""
        mu = self.actor(obs)
        return (mu + self.cfg.action_noise * self.randn_like(mu)).clamp(-1.0, 1.0)

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(obs)

    def compute_q_loss(self, b: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():  # y is a fixed regression target
            mu_targ_next = self.actor_targ(b.next_obs)  # (B, |A|)
            eps = self.cfg.target_noise * self.randn_like(mu_targ_next)
            a2 = smoothed_target_action(mu_targ_next, eps, self.cfg.noise_clip)
            y = td3_target(b.rew, b.terminated, self.critic_targ(b.next_obs, a2), self.cfg.gamma)
        q = self.critic(b.obs, b.act)  # (2, B): both critics in one batched call
        return q_loss(q, y), q.detach()

    def compute_pi_loss(self, obs: torch.Tensor) -> torch.Tensor:
        return pi_loss(self.critic(obs, self.actor(obs), member=0)[..., 0, :])

    def q_step(self, b: Batch) -> dict[str, torch.Tensor]:
        """Line 13: both critics toward the clipped double-Q target, one optimiser step."""
        loss_q, q = self._q_loss(b)
        descend(self.critic_opt, loss_q.sum())
        self.n_critic_steps += 1
        return {"loss/q": loss_q.detach(), "debug/q1_mean": q[..., 0, :].mean(dim=-1),
                "debug/q2_mean": q[..., 1, :].mean(dim=-1)}

    def pi_step(self, obs: torch.Tensor) -> dict[str, torch.Tensor]:
        """Line 14: one ascent step on Q_φ1(s, μ_θ(s)) (touches only θ)."""
        # freeze the critics so the policy step leaves them (and their grads) alone
        self.critic.requires_grad_(False)
        loss_pi = self._pi_loss(obs)
        descend(self.actor_opt, loss_pi.sum())
        self.critic.requires_grad_(True)
        return {"loss/pi": loss_pi.detach()}

    def update(self, b: Batch) -> dict[str, torch.Tensor]:
        """One critic step; every `policy_delay`-th call also lines 14–15 (trick 2)."""
        info = self.q_step(b)
        if self.n_critic_steps % self.cfg.policy_delay:
            return info  # policy and targets wait for policy_delay critic steps
        info |= self.pi_step(b.obs)
        # line 15: the targets move only on the delayed steps too
        polyak_update(self.critic_targ, self.critic, self.cfg.rho)
        polyak_update(self.actor_targ, self.actor, self.cfg.rho)
        return info

    def state_dict(self) -> dict[str, Any]:
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "actor_targ": self.actor_targ.state_dict(),
                "critic_targ": self.critic_targ.state_dict(),
                "actor_opt": self.actor_opt.state_dict(),
                "critic_opt": self.critic_opt.state_dict(),
                "n_critic_steps": self.n_critic_steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in ("actor", "critic", "actor_targ", "critic_targ", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        self.n_critic_steps = int(state["n_critic_steps"])


def train(cfg: Config, run: Run) -> dict[str, Any]:
    return train_actor_critic(cfg, run, lambda spaces, device: TD3(cfg, spaces, device))


stack_seeds = multiseed.deterministic_stack(TD3)
"""One TD3 over K seeds' agents (`tdrl.loops.multiseed`), their networks stacked."""


def train_seeds(cfgs: Sequence[Config], runs: Sequence[Run], group_dir: Path) -> list[dict[str, Any]]:
    """`tdrl train td3 --seeds 0-7`: the seeds in one process, networks stacked."""
    return multiseed.train_seeds(cfgs, runs, group_dir,
                                 lambda cfg: lambda spaces, device: TD3(cfg, spaces, device),
                                 stack_seeds, cfgs[0].update_every)


load_policy = deterministic_actor_policy
