"""Proximal Policy Optimisation with the clipped surrogate (Schulman et al. 2017, arXiv:1707.06347).

Ratio:      ρ_t(θ) = π_θ(a_t|s_t) / π_θold(a_t|s_t) = exp(log π_θ − log π_θold)
Surrogate:  L^CLIP(θ) = E_t[ min(ρ_t Â_t, clip(ρ_t, 1 − ε, 1 + ε) Â_t) ]            (eq. 7)
Value:      L^VF(φ) = E_t[(V_φ(s_t) − R̂_t)²], R̂_t = Â_t + V_φold(s_t) (no ½, as in eq. 9);
            optionally clipped to V_old + clip(V − V_old, −ε_v, ε_v), the larger error taken
Objective:  maximise L^CLIP − c_1 L^VF + c_2 H[π_θ](s_t)                              (eq. 9)
Advantages: GAE(γ, λ) over fixed-length rollouts of N sub-envs; cut episodes bootstrap with
            V(s_T), time-limit truncations with V(true final observation)             (eq. 11)
Each rollout is reused for `n_epochs` passes of shuffled minibatches (Algorithm 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from tdrl.config import OnPolicyConfig, run_defaults
from tdrl.envs.spaces import Spaces
from tdrl.errors import ConfigError
from tdrl.evaluation import Policy
from tdrl.fast import FlatParameters, adam
from tdrl.fast import step as adam_step
from tdrl.loops.onpolicy import Rollout, rms_from_state, train_onpolicy, trained_policy
from tdrl.loops.onpolicy import make_eval_env as make_eval_env  # `tdrl eval`: whole Atari games
from tdrl.onpolicy import gae, make_networks, make_policy, next_state_values, normalize
from tdrl.run import Run

# ---- the math ----------------------------------------------------------------------------


def clipped_surrogate_loss(logp: torch.Tensor, logp_old: torch.Tensor, adv: torch.Tensor,
                           clip: float) -> torch.Tensor:
    """−L^CLIP = −mean min(ρ Â, clip(ρ, 1 − ε, 1 + ε) Â)   (eq. 7, negated for descent)."""
    ratio = torch.exp(logp - logp_old)
    return -torch.min(ratio * adv, torch.clamp(ratio, 1.0 - clip, 1.0 + clip) * adv).mean()


def value_loss(v: torch.Tensor, v_old: torch.Tensor, ret: torch.Tensor,
               clip: float | None) -> torch.Tensor:
    """L^VF = mean (V − R̂)² (eq. 9); clipped: mean max((V − R̂)², (V_old + clip(V − V_old) − R̂)²)."""
    err = (v - ret) ** 2
    if clip is not None:
        v_clipped = v_old + torch.clamp(v - v_old, -clip, clip)
        err = torch.max(err, (v_clipped - ret) ** 2)
    return err.mean()


def ppo_loss(cfg: Config, policy: Any, value: torch.nn.Module, obs: torch.Tensor,
             act: torch.Tensor, logp_old: torch.Tensor, adv: torch.Tensor, ret: torch.Tensor,
             v_old: torch.Tensor, clip: float) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """−(L^CLIP − c_1 L^VF + c_2 H) on one minibatch, and its detached parts."""
    if cfg.normalize_advantage:
        adv = normalize(adv)  # per minibatch, as in the reference implementation
    logp, entropy = policy.log_prob_entropy(obs, act)
    pi_loss = clipped_surrogate_loss(logp, logp_old, adv, clip)
    v_loss = value_loss(value(obs).squeeze(-1), v_old, ret, cfg.clip_range_vf)
    loss = pi_loss + cfg.vf_coef * v_loss
    if cfg.ent_coef:  # with c_2 = 0 the entropy term would only lengthen the backward pass
        loss = loss - cfg.ent_coef * entropy.mean()
    info = {"loss/policy": pi_loss.detach(), "loss/value": v_loss.detach(),
            "train/entropy": entropy.detach().mean()}
    return loss, info


# ---- config ------------------------------------------------------------------------------


@dataclass(frozen=True)
@run_defaults(total_steps=1_000_000, log_every=2_048)
class Config(OnPolicyConfig):
    batch_size: int = 64
    """Minibatch size of the gradient steps."""
    n_epochs: int = 10
    """Passes over each rollout."""
    clip_range: float = 0.2
    """ε of the clipped surrogate."""
    anneal_clip: bool = False
    """Decay ε linearly to 0 over training."""
    clip_range_vf: float | None = None
    """Clip V − V_old to ±this in the value loss (None: unclipped value loss)."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient c_2."""
    vf_coef: float = 0.5
    """Value loss coefficient c_1."""
    lr: float = 3e-4
    """Adam step size (policy and value share one optimiser)."""
    anneal_lr: bool = False
    """Decay the step size linearly to 0 over training."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if min(self.batch_size, self.n_epochs) < 1:
            raise ConfigError("batch_size and n_epochs must be >= 1; e.g. --batch-size 64")
        if self.batch_size > self.n_steps * self.num_envs:
            raise ConfigError(f"batch_size {self.batch_size} exceeds the rollout "
                              f"n_steps × num_envs = {self.n_steps * self.num_envs}; lower it")
        if self.clip_range <= 0 or (self.clip_range_vf is not None and self.clip_range_vf <= 0):
            raise ConfigError("clip_range (and clip_range_vf if set) must be > 0; e.g. 0.2")
        if self.lr <= 0:
            raise ConfigError(f"lr must be > 0, got {self.lr}")


# ---- training ----------------------------------------------------------------------------


def update(cfg: Config, ro: Rollout, policy: Any, value: torch.nn.Module,
           opt: torch.optim.Optimizer, params: FlatParameters, clip: float,
           gen: torch.Generator) -> dict[str, torch.Tensor]:
    """GAE on the rollout, then n_epochs of shuffled minibatch steps on the PPO loss."""
    next_v = next_state_values(ro.values, ro.last_values, ro.terminated, ro.truncated,
                               ro.final_values)
    adv = gae(ro.rew, ro.values, next_v, ro.episode_end, cfg.gamma, cfg.gae_lambda)
    ret = adv + ro.values  # R̂_t: λ-return targets of V
    obs, act = ro.obs.flatten(0, 1), ro.act.flatten(0, 1)
    logp_old, v_old = ro.logp.flatten(), ro.values.flatten()
    adv, ret = adv.flatten(), ret.flatten()
    n = adv.shape[0]
    infos: list[dict[str, torch.Tensor]] = []
    for _ in range(cfg.n_epochs):
        perm = torch.randperm(n, generator=gen)
        # shuffle once per epoch; minibatches are then views, not gathers
        data = [x[perm] for x in (obs, act, logp_old, adv, ret, v_old)]
        for start in range(0, n, cfg.batch_size):
            mb = [x[start:start + cfg.batch_size] for x in data]
            loss, info = ppo_loss(cfg, policy, value, *mb, clip)
            params.zero_grad()
            loss.backward()
            if cfg.max_grad_norm is not None:
                info["debug/grad_norm"] = params.clip_grad_norm(cfg.max_grad_norm)
            adam_step(opt)
            infos.append(info)
    metrics = {k: torch.stack([i[k] for i in infos]).mean() for k in infos[0]}
    with torch.no_grad():  # how far the whole update moved π, on the whole batch
        log_ratio = policy.log_prob_entropy(obs, act)[0] - logp_old
        # KL(old‖new) ≈ E[(ρ − 1) − log ρ]: unbiased and non-negative (Schulman 2020)
        metrics["debug/approx_kl"] = ((log_ratio.exp() - 1.0) - log_ratio).mean()
        metrics["debug/clip_fraction"] = ((log_ratio.exp() - 1.0).abs() > clip).float().mean()
    # fraction of the return variance the critic explains (1: perfect, ≤ 0: useless)
    metrics["debug/explained_variance"] = 1.0 - (ret - v_old).var() / (ret.var() + 1e-8)
    return metrics


class PPO:
    """π_θ and V_φ with one Adam over both (a flat parameter buffer: fewer kernels per step)."""

    def __init__(self, cfg: Config, spaces: Spaces):
        self.cfg = cfg
        self.policy, self.value = make_networks(cfg, spaces)
        self.params = FlatParameters([self.policy, self.value])
        self.opt = adam([self.params.param], cfg.lr, eps=1e-5)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.complete_episodes, self.critic = False, self.value  # GAE over fixed-length rollouts

    def update(self, ro: Rollout, step: int) -> dict[str, torch.Tensor]:
        # linear annealing factor, 1 → 0, of the rollout that was just collected
        remaining = 1.0 - (step - ro.rew.numel()) / self.cfg.total_steps
        if self.cfg.anneal_lr:
            for group in self.opt.param_groups:
                group["lr"] = self.cfg.lr * remaining
        clip = self.cfg.clip_range * remaining if self.cfg.anneal_clip else self.cfg.clip_range
        metrics = update(self.cfg, ro, self.policy, self.value, self.opt, self.params, clip,
                         self.generator)
        return metrics | {"train/lr": torch.tensor(self.opt.param_groups[0]["lr"])}

    def state_dict(self) -> dict[str, Any]:
        return {"policy": self.policy.state_dict(), "value": self.value.state_dict(),
                "opt": self.opt.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.value.load_state_dict(state["value"])
        self.opt.load_state_dict(self.params.optimizer_state(state["opt"]))


def train(cfg: Config, run: Run) -> dict[str, Any]:
    return train_onpolicy(cfg, run, lambda spaces: PPO(cfg, spaces), "ppo")


def load_policy(payload: dict[str, Any], device: str = "cpu") -> Policy:
    """π_θ from a ppo checkpoint: the mode action, or sampled (`tdrl.policy`)."""
    cfg, s = payload["config"], payload["state"]
    info = Spaces.from_state(s["spaces"])
    policy = make_policy(info, tuple(cfg["hidden"]), cfg["activation"], cfg["log_std_init"],
                         ortho_init=False)
    policy.load_state_dict(s["agent"]["policy"])
    return trained_policy(policy, info, rms_from_state(s["collector"]["obs_rms"]))
