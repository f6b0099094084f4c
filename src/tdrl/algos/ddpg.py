"""Deep Deterministic Policy Gradient (Lillicrap et al. 2016), as the lecture's Algorithm 1.

    line 4   a = clip(μ_θ(s) + ε, a_Low, a_High),  ε ~ N(0, σ)
    line 12  y(r, s', d) = r + γ (1 − d) Q_φtarg(s', μ_θtarg(s'))
    line 13  ∇_φ 1/|B| Σ (Q_φ(s, a) − y(r, s', d))²                       (MSBE, gradient descent)
    line 14  ∇_θ 1/|B| Σ Q_φ(s, μ_θ(s))                                    (gradient ascent)
    line 15  φ_targ ← ρ φ_targ + (1 − ρ) φ,   θ_targ ← ρ θ_targ + (1 − ρ) θ

Actions live in [-1, 1] (tanh actor) and are rescaled to the env's bounds by the shared loop
(`tdrl.loops.actor_critic`), so clip(·, a_Low, a_High) is clamp(·, −1, 1) and σ is in units of half the
action range. Exploration noise is Gaussian as in the lecture (the paper used Ornstein–Uhlenbeck).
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


def ddpg_target(rew: torch.Tensor, terminated: torch.Tensor, q_targ_next: torch.Tensor,
                gamma: float) -> torch.Tensor:
    """Line 12: y = r + γ (1 − d) Q_φtarg(s', μ_θtarg(s')); d = terminated only (truncation
    bootstraps). All (..., B), a leading dimension being one agent per seed
    (`tdrl.loops.multiseed`)."""
    return rew + gamma * (1.0 - terminated) * q_targ_next


def q_loss(q: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Line 13: mean-squared Bellman error 1/|B| Σ (Q_φ(s, a) − y)²; q, y: (..., B) → (...),
    one loss per seed."""
    return ((q - y) ** 2).mean(dim=-1)


def pi_loss(q_pi: torch.Tensor) -> torch.Tensor:
    """Line 14 as a loss to minimise: −1/|B| Σ Q_φ(s, μ_θ(s)) (descent on it = ascent on Q);
    q_pi: (..., B) → (...)."""
    return -q_pi.mean(dim=-1)


# ---- config ------------------------------------------------------------------------------


@dataclass(frozen=True)
@run_defaults(env="Pendulum-v1", actor_lr=1e-3, critic_lr=1e-3, learning_starts=10_000)
class Config(ActorCriticConfig):
    action_noise: float = 0.1
    """σ of the Gaussian exploration noise ε (line 4), in units of half the action range."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.action_noise < 0:
            raise ConfigError(f"action_noise must be >= 0, got {self.action_noise}")


# ---- the agent ---------------------------------------------------------------------------


class DDPG:
    """μ_θ, Q_φ, their targets and optimisers; `update` is lines 11–15 on one batch.

    `tdrl.loops.multiseed` passes K seeds' networks stacked (`stacked`): every tensor then has a
    leading seed dimension, ε comes from one generator per seed (`randn_like`), and each loss is
    one value per seed whose sum is descended (seeds share no parameter)."""

    def __init__(self, cfg: Config, spaces: Spaces, device: torch.device | str = "cpu",
                 stacked: StackedNets | None = None):
        self.cfg = cfg
        if stacked is None:
            self.actor: Any = deterministic_actor(spaces.obs_dim, spaces.act_dim,
                                                  cfg.actor_hidden, spaces.obs_keys).to(device)
            self.critic: Any = QEnsemble(1, spaces.obs_dim, spaces.act_dim,
                                         cfg.critic_hidden, spaces.obs_keys).to(device)
            self.randn_like: Callable[[torch.Tensor], torch.Tensor] = torch.randn_like
        else:
            self.actor, self.critic, _, self.randn_like = stacked
        self.actor_targ = frozen_copy(self.actor)  # line 2: θ_targ ← θ, φ_targ ← φ
        self.critic_targ = frozen_copy(self.critic)
        self.actor_opt = adam(self.actor.parameters(), cfg.actor_lr)
        self.critic_opt = adam(self.critic.parameters(), cfg.critic_lr)
        self._q_loss = maybe_compile(self.compute_q_loss, cfg.compile)
        self._pi_loss = maybe_compile(self.compute_pi_loss, cfg.compile)

    def explore(self, obs: torch.Tensor) -> torch.Tensor:
        """Line 4: a = clip(μ_θ(s) + ε, −1, 1), ε ~ N(0, σ)."""
        mu = self.actor(obs)
        return (mu + self.cfg.action_noise * self.randn_like(mu)).clamp(-1.0, 1.0)

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(obs)

    def compute_q_loss(self, b: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():  # y is a fixed regression target: no gradient through the targets
            q_targ_next = self.critic_targ(b.next_obs, self.actor_targ(b.next_obs))[..., 0, :]
            y = ddpg_target(b.rew, b.terminated, q_targ_next, self.cfg.gamma)
        q = self.critic(b.obs, b.act)[..., 0, :]  # (B,) or, stacked, (K, B)
        return q_loss(q, y), q.detach()

    def compute_pi_loss(self, obs: torch.Tensor) -> torch.Tensor:
        return pi_loss(self.critic(obs, self.actor(obs))[..., 0, :])

    def q_step(self, b: Batch) -> dict[str, torch.Tensor]:
        """Lines 12–13: target y and one descent step on the MSBE (touches only φ)."""
        loss_q, q = self._q_loss(b)
        descend(self.critic_opt, loss_q.sum())
        return {"loss/q": loss_q.detach(), "debug/q_mean": q.mean(dim=-1)}

    def pi_step(self, obs: torch.Tensor) -> dict[str, torch.Tensor]:
        """Line 14: one ascent step on Q_φ(s, μ_θ(s)) (touches only θ)."""
        # freeze Q_φ so the policy step computes (and changes) no critic gradient
        self.critic.requires_grad_(False)
        loss_pi = self._pi_loss(obs)
        descend(self.actor_opt, loss_pi.sum())
        self.critic.requires_grad_(True)
        return {"loss/pi": loss_pi.detach()}

    def update(self, b: Batch) -> dict[str, torch.Tensor]:
        """Lines 12–15 in the lecture's order on one sampled batch B."""
        info = self.q_step(b)
        info |= self.pi_step(b.obs)
        # line 15: Polyak-average both targets toward the online networks
        polyak_update(self.critic_targ, self.critic, self.cfg.rho)
        polyak_update(self.actor_targ, self.actor, self.cfg.rho)
        return info

    def state_dict(self) -> dict[str, Any]:
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "actor_targ": self.actor_targ.state_dict(),
                "critic_targ": self.critic_targ.state_dict(),
                "actor_opt": self.actor_opt.state_dict(),
                "critic_opt": self.critic_opt.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in ("actor", "critic", "actor_targ", "critic_targ", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])


def train(cfg: Config, run: Run) -> dict[str, Any]:
    return train_actor_critic(cfg, run, lambda spaces, device: DDPG(cfg, spaces, device))


stack_seeds = multiseed.deterministic_stack(DDPG)
"""One DDPG over K seeds' agents (`tdrl.loops.multiseed`), their networks stacked."""


def train_seeds(cfgs: Sequence[Config], runs: Sequence[Run], group_dir: Path) -> list[dict[str, Any]]:
    """`tdrl train ddpg --seeds 0-7`: the seeds in one process, networks stacked."""
    return multiseed.train_seeds(cfgs, runs, group_dir,
                                 lambda cfg: lambda spaces, device: DDPG(cfg, spaces, device),
                                 stack_seeds, cfgs[0].update_every)


load_policy = deterministic_actor_policy
