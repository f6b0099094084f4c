"""Vanilla policy gradient (REINFORCE) with the lecture's three choices of Ψ_t.

Objective:  J(π_θ) = E_{τ~π_θ}[R(τ)],  R(τ) = Σ_t r_t
Gradient:   ∇_θ J = E_τ[ Σ_t ∇_θ log π_θ(a_t|s_t) Ψ_t ]  with Ψ_t one of
            return        R(τ)                         (whole-episode return)
            reward_to_go  Σ_{t' ≥ t} r_{t'}            (past rewards do not depend on a_t)
            advantage     A^π(s_t, a_t) = Q^π − V^π    (GAE(λ) with a learned V_φ; λ = 1: MC)
Update:     θ_{k+1} = θ_k + α ∇_θ J  (one Adam step on the surrogate −mean(log π · Ψ) per batch)
Baseline:   V_φ fitted by regression on the λ-returns Â_t + V_φold(s_t) (advantage only).

Episodes cut by a fixed-length rollout: `return` and `reward_to_go` use complete episodes
only (the collector resets every sub-env and lets each finish its last episode; see
`tdrl.loops.onpolicy.Collector`), so Ψ_t is the exact Monte-Carlo sum with no value function.
`advantage` uses fixed-length rollouts and bootstraps cut episodes with V_φ(s_T), and
time-limit truncations with V_φ(true final observation).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import torch

from tdrl.config import OnPolicyConfig, run_defaults
from tdrl.envs.spaces import Spaces
from tdrl.errors import ConfigError
from tdrl.evaluation import Policy
from tdrl.fast import adam, clip_grad_norm
from tdrl.loops.onpolicy import Rollout, rms_from_state, train_onpolicy, trained_policy
from tdrl.loops.onpolicy import make_eval_env as make_eval_env  # `tdrl eval`: whole Atari games
from tdrl.onpolicy import (
    episode_return,
    gae,
    make_networks,
    make_policy,
    next_state_values,
    normalize,
    reward_to_go,
)
from tdrl.run import Run

Estimator = Literal["return", "reward_to_go", "advantage"]

# ---- the math ----------------------------------------------------------------------------


def policy_gradient_loss(logp: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
    """−(1/|D|) Σ_t log π_θ(a_t|s_t) Ψ_t; its gradient is −ĝ, so descending it ascends J."""
    return -(logp * psi).mean()


def value_loss(v: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L(φ) = mean (V_φ(s_t) − R̂_t)²."""
    return ((v - target) ** 2).mean()


def estimate_psi(ro: Rollout, estimator: Estimator, gamma: float, lam: float
                 ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """(Ψ_t, value targets or None), both (T, N), for the chosen estimator."""
    end = ro.episode_end
    if estimator == "return":
        return episode_return(ro.rew, end, gamma), None
    if estimator == "reward_to_go":
        return reward_to_go(ro.rew, end, gamma), None
    next_v = next_state_values(ro.values, ro.last_values, ro.terminated, ro.truncated,
                               ro.final_values)
    adv = gae(ro.rew, ro.values, next_v, end, gamma, lam)
    return adv, adv + ro.values  # λ-return targets for V_φ


# ---- config ------------------------------------------------------------------------------


@dataclass(frozen=True)
@run_defaults(
    total_steps=200_000,
    gae_lambda=0.97,
    n_steps=250,
    max_grad_norm=None,
    num_envs=8,
    eval_every=20_000,
    log_every=2_000,
)
class Config(OnPolicyConfig):
    estimator: Estimator = "advantage"
    """Ψ_t: return = R(τ); reward_to_go = Σ_{t'≥t} r_t'; advantage = GAE(λ) with a learned V."""
    pi_lr: float = 3e-3
    """Adam step size α for the policy."""
    vf_lr: float = 1e-3
    """Adam step size for the value function."""
    vf_iters: int = 40
    """Full-batch value regression steps per update (advantage estimator)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("pi_lr", "vf_lr"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.vf_iters < 0:
            raise ConfigError(f"vf_iters must be >= 0, got {self.vf_iters}; e.g. --vf-iters 40")


# ---- training ----------------------------------------------------------------------------


def update(cfg: Config, ro: Rollout, policy: torch.nn.Module, value: torch.nn.Module,
           pi_opt: torch.optim.Optimizer, vf_opt: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    """One policy-gradient step and the baseline fit; returns detached metrics."""
    psi, v_target = estimate_psi(ro, cfg.estimator, cfg.gamma, cfg.gae_lambda)
    keep = ro.mask.flatten().bool()  # complete-episode mode drops unfinished tails
    obs = ro.obs.flatten(0, 1)[keep]
    act = ro.act.flatten(0, 1)[keep]
    psi = psi.flatten()[keep]
    if cfg.normalize_advantage:
        psi = normalize(psi)

    logp, entropy = policy.log_prob_entropy(obs, act)
    pi_loss = policy_gradient_loss(logp, psi)
    pi_opt.zero_grad(set_to_none=True)
    pi_loss.backward()
    grad_norm = (clip_grad_norm([p.grad for p in policy.parameters()], cfg.max_grad_norm)
                 if cfg.max_grad_norm is not None else torch.zeros(()))
    pi_opt.step()

    metrics = {"loss/policy": pi_loss.detach(), "train/entropy": entropy.detach().mean(),
               "debug/grad_norm": grad_norm, "debug/kept_fraction": keep.float().mean()}
    if v_target is not None:
        target = v_target.flatten()[keep]
        for _ in range(cfg.vf_iters):
            v_loss = value_loss(value(obs).squeeze(-1), target)
            vf_opt.zero_grad(set_to_none=True)
            v_loss.backward()
            vf_opt.step()
        if cfg.vf_iters:
            metrics["loss/value"] = v_loss.detach()
    return metrics


class VPG:
    """π_θ, V_φ and their optimisers; `update` is one policy-gradient step and the baseline fit."""

    def __init__(self, cfg: Config, spaces: Spaces):
        self.cfg = cfg
        self.policy, self.value = make_networks(cfg, spaces)
        self.pi_opt = adam(self.policy.parameters(), cfg.pi_lr)
        self.vf_opt = adam(self.value.parameters(), cfg.vf_lr)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        # R(τ) and reward-to-go need whole episodes; GAE needs V during collection
        self.complete_episodes = cfg.estimator != "advantage"
        self.critic = self.value if cfg.estimator == "advantage" else None

    def update(self, ro: Rollout, step: int) -> dict[str, torch.Tensor]:
        return update(self.cfg, ro, self.policy, self.value, self.pi_opt, self.vf_opt)

    def state_dict(self) -> dict[str, Any]:
        return {"policy": self.policy.state_dict(), "value": self.value.state_dict(),
                "pi_opt": self.pi_opt.state_dict(), "vf_opt": self.vf_opt.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in ("policy", "value", "pi_opt", "vf_opt"):
            getattr(self, name).load_state_dict(state[name])


def train(cfg: Config, run: Run) -> dict[str, Any]:
    return train_onpolicy(cfg, run, lambda spaces: VPG(cfg, spaces), f"vpg/{cfg.estimator}")


def load_policy(payload: dict[str, Any], device: str = "cpu") -> Policy:
    """π_θ from a vpg checkpoint: the mode action, or sampled (`tdrl.policy`)."""
    cfg, s = payload["config"], payload["state"]
    info = Spaces.from_state(s["spaces"])
    policy = make_policy(info, tuple(cfg["hidden"]), cfg["activation"], cfg["log_std_init"],
                         ortho_init=False)
    policy.load_state_dict(s["agent"]["policy"])
    return trained_policy(policy, info, rms_from_state(s["collector"]["obs_rms"]))
