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
`tdrl.onpolicy.Collector`), so Ψ_t is the exact Monte-Carlo sum with no value function.
`advantage` uses fixed-length rollouts and bootstraps cut episodes with V_φ(s_T), and
time-limit truncations with V_φ(true final observation).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

import torch

from tdrl.envs.vector import make_vec_env
from tdrl.errors import ConfigError
from tdrl.evaluation import Policy
from tdrl.onpolicy import (
    Collector,
    Rollout,
    check_onpolicy_settings,
    clip_grad_norm,
    deterministic_policy,
    episode_return,
    evaluate_and_log,
    gae,
    make_policy,
    make_value,
    next_state_values,
    normalize,
    reward_to_go,
    rms_from_state,
    space_info,
)
from tdrl.run import Run
from tdrl.utils import flush_denormals, seed_everything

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
class Config:
    env: str = "CartPole-v1"
    """Gymnasium id (Discrete or flat Box actions, flat Box observations)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments for gymnasium.make."""
    seed: int = 0
    """Seed of env resets, action sampling and network initialisation."""
    total_steps: int = 200_000
    """Environment steps to train for (all simulated steps count, masked ones included)."""
    estimator: Estimator = "advantage"
    """Ψ_t: return = R(τ); reward_to_go = Σ_{t'≥t} r_t'; advantage = GAE(λ) with a learned V."""
    gamma: float = 0.99
    """Discount γ (1.0 gives the lecture's undiscounted R(τ) and reward-to-go)."""
    gae_lambda: float = 0.97
    """λ of GAE for the advantage estimator (1.0: Monte-Carlo advantages R̂_t − V(s_t))."""
    normalize_advantage: bool = True
    """Standardise Ψ over the batch (a constant shift/scale per batch; reduces variance)."""
    n_steps: int = 250
    """Steps per sub-env per update (complete-episode estimators run on to each episode end)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the policy and the value network."""
    activation: Literal["tanh", "relu"] = "tanh"
    """Hidden activation."""
    ortho_init: bool = True
    """Orthogonal initialisation (policy head gain 0.01: a near-uniform first policy)."""
    log_std_init: float = 0.0
    """Initial log σ of the Gaussian policy (Box actions)."""
    pi_lr: float = 3e-3
    """Adam step size α for the policy."""
    vf_lr: float = 1e-3
    """Adam step size for the value function."""
    vf_iters: int = 40
    """Full-batch value regression steps per update (advantage estimator)."""
    max_grad_norm: float | None = None
    """Clip the policy gradient's global norm to this (None: no clipping)."""
    normalize_obs: bool = False
    """Standardise observations with running statistics."""
    normalize_reward: bool = False
    """Divide rewards by the running std of the discounted return."""
    device: str = "cpu"
    """cpu or auto (= cpu): small MLPs evaluated once per env step gain nothing from a GPU."""
    num_envs: int = 8
    """Parallel sub-envs (SAME_STEP autoreset)."""
    eval_episodes: int = 10
    """Deterministic-policy episodes per evaluation."""
    eval_every: int = 20_000
    """Evaluate every this many env steps (0: only at the end)."""
    log_every: int = 2_000
    """Log metrics every this many env steps (at the next update)."""
    checkpoint_every: int = 50_000
    """Checkpoint every this many env steps (0: only at the end)."""
    threads: int = 1
    """Torch intra-op threads."""

    def __post_init__(self) -> None:
        check_onpolicy_settings(self)
        for name in ("pi_lr", "vf_lr"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.n_steps < 1 or self.vf_iters < 0:
            raise ConfigError("n_steps must be >= 1 and vf_iters >= 0; e.g. --n-steps 250")
        if self.max_grad_norm is not None and self.max_grad_norm <= 0:
            raise ConfigError("max_grad_norm must be > 0 or null (no clipping)")
        if self.eval_every < 0:
            raise ConfigError("eval_every must be >= 0 (0: evaluate at the end only)")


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
    grad_norm = (clip_grad_norm(list(policy.parameters()), cfg.max_grad_norm)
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


def train(cfg: Config, run: Run) -> dict[str, Any]:
    with flush_denormals():  # Adam's second moments decay into slow denormal floats
        return _train(cfg, run)


def _train(cfg: Config, run: Run) -> dict[str, Any]:
    seed_everything(cfg.seed)
    envs = make_vec_env(cfg.env, cfg.num_envs, cfg.env_kwargs)
    info = space_info(envs.single_observation_space, envs.single_action_space, cfg.env)
    policy = make_policy(info, cfg.hidden, cfg.activation, cfg.log_std_init, cfg.ortho_init)
    value = make_value(info.obs_dim, cfg.hidden, cfg.activation, cfg.ortho_init)
    pi_opt = torch.optim.Adam(policy.parameters(), lr=cfg.pi_lr, fused=True)
    vf_opt = torch.optim.Adam(value.parameters(), lr=cfg.vf_lr, fused=True)
    gen = torch.Generator().manual_seed(cfg.seed)
    collector = Collector(envs, info, cfg.seed, cfg.normalize_obs, cfg.normalize_reward, cfg.gamma)
    complete = cfg.estimator != "advantage"
    critic = value if cfg.estimator == "advantage" else None

    step, iteration = run.start_step, 0
    if run.resume_state is not None:
        s = run.resume_state
        policy.load_state_dict(s["policy"])
        value.load_state_dict(s["value"])
        pi_opt.load_state_dict(s["pi_opt"])
        vf_opt.load_state_dict(s["vf_opt"])
        gen.set_state(s["generator"])
        collector.load_state_dict(s["collector"])
        iteration = s["iteration"]

    def state() -> dict[str, Any]:
        return {"policy": policy.state_dict(), "value": value.state_dict(),
                "pi_opt": pi_opt.state_dict(), "vf_opt": vf_opt.state_dict(),
                "generator": gen.get_state(), "collector": collector.state_dict(),
                "iteration": iteration, "space": info._asdict()}

    if not complete:
        collector.reset(iteration)  # fixed-length rollouts continue episodes across updates
    progress = run.progress(cfg.total_steps, f"vpg/{cfg.estimator}")
    last_log = last_ckpt = last_eval = step
    returns: list[float] = []
    lengths: list[int] = []
    t0, steps0 = time.perf_counter(), step
    while step < cfg.total_steps:
        if complete:
            collector.reset(iteration)  # seeded by the update index: resume replays exactly
        ro = collector.collect(policy, critic, cfg.n_steps, gen, complete_episodes=complete)
        step += ro.rew.numel()
        iteration += 1
        metrics = update(cfg, ro, policy, value, pi_opt, vf_opt)
        for ret, length in collector.pop_episodes():
            returns.append(ret)
            lengths.append(length)
        if step - last_log >= cfg.log_every or step >= cfg.total_steps:
            last_log = step
            if returns:
                metrics["train/episode_return"] = torch.tensor(returns).mean()
                metrics["train/episode_length"] = torch.tensor(lengths, dtype=torch.float).mean()
                returns, lengths = [], []
            metrics["charts/sps"] = (step - steps0) / (time.perf_counter() - t0)
            run.log(step, metrics)
        if cfg.eval_every and step - last_eval >= cfg.eval_every and step < cfg.total_steps:
            last_eval = step
            evaluate_and_log(cfg, run, step, policy, info, collector)
        progress.update(step, ret=run.last_logged.get("train/episode_return", 0.0))
        if cfg.checkpoint_every and step - last_ckpt >= cfg.checkpoint_every:
            last_ckpt = step
            run.save_checkpoint(step, state())
    progress.close()
    envs.close()
    run.save_checkpoint(step, state())
    summary: dict[str, Any] = {"updates": iteration,
                               "train_return": run.last_logged.get("train/episode_return")}
    if cfg.eval_episodes:
        summary |= evaluate_and_log(cfg, run, step, policy, info, collector)
    return summary



def load_policy(payload: dict[str, Any], device: str = "cpu") -> Policy:
    """Deterministic policy (argmax / mean) from a vpg checkpoint."""
    from tdrl.onpolicy import SpaceInfo

    cfg, s = payload["config"], payload["state"]
    info = SpaceInfo(**s["space"])
    policy = make_policy(info, tuple(cfg["hidden"]), cfg["activation"], cfg["log_std_init"],
                         ortho_init=False)
    policy.load_state_dict(s["policy"])
    return deterministic_policy(policy, info, rms_from_state(s["collector"]["obs_rms"]))
