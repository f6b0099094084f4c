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

import time
from dataclasses import dataclass, field
from typing import Any, Literal

import torch

from tdrl.envs.vector import make_vec_env
from tdrl.errors import ConfigError
from tdrl.evaluation import Policy
from tdrl.onpolicy import (
    Collector,
    FlatParameters,
    Rollout,
    SpaceInfo,
    adam_step,
    check_onpolicy_settings,
    deterministic_policy,
    evaluate_and_log,
    gae,
    make_policy,
    make_value,
    next_state_values,
    normalize,
    rms_from_state,
    space_info,
)
from tdrl.run import Run
from tdrl.utils import flush_denormals, seed_everything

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
class Config:
    env: str = "CartPole-v1"
    """Gymnasium id (Discrete or flat Box actions, flat Box observations)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments for gymnasium.make."""
    seed: int = 0
    """Seed of env resets, action sampling, minibatch shuffling and initialisation."""
    total_steps: int = 1_000_000
    """Environment steps to train for."""
    n_steps: int = 2048
    """Rollout length per sub-env per update (the batch is n_steps × num_envs)."""
    batch_size: int = 64
    """Minibatch size of the gradient steps."""
    n_epochs: int = 10
    """Passes over each rollout."""
    gamma: float = 0.99
    """Discount γ."""
    gae_lambda: float = 0.95
    """λ of GAE (1.0: Monte-Carlo advantages)."""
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
    max_grad_norm: float | None = 0.5
    """Clip the global gradient norm to this (None: no clipping)."""
    lr: float = 3e-4
    """Adam step size (policy and value share one optimiser)."""
    anneal_lr: bool = False
    """Decay the step size linearly to 0 over training."""
    normalize_advantage: bool = True
    """Standardise advantages per minibatch."""
    normalize_obs: bool = False
    """Standardise observations with running statistics (stored in checkpoints)."""
    normalize_reward: bool = False
    """Divide rewards by the running std of the discounted return."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the (separate) policy and value networks."""
    activation: Literal["tanh", "relu"] = "tanh"
    """Hidden activation."""
    ortho_init: bool = True
    """Orthogonal initialisation (policy head gain 0.01, value head 1)."""
    log_std_init: float = 0.0
    """Initial log σ of the Gaussian policy (Box actions)."""
    device: str = "cpu"
    """cpu or auto (= cpu): small MLPs evaluated once per env step gain nothing from a GPU."""
    num_envs: int = 1
    """Parallel sub-envs (SAME_STEP autoreset)."""
    eval_episodes: int = 10
    """Deterministic-policy episodes per evaluation."""
    eval_every: int = 0
    """Evaluate every this many env steps (0: only at the end)."""
    log_every: int = 2_048
    """Log metrics every this many env steps (at the next update)."""
    checkpoint_every: int = 100_000
    """Checkpoint every this many env steps (0: only at the end)."""
    threads: int = 1
    """Torch intra-op threads."""

    def __post_init__(self) -> None:
        check_onpolicy_settings(self)
        if min(self.n_steps, self.batch_size, self.n_epochs) < 1:
            raise ConfigError("n_steps, batch_size and n_epochs must be >= 1")
        if self.batch_size > self.n_steps * self.num_envs:
            raise ConfigError(f"batch_size {self.batch_size} exceeds the rollout "
                              f"n_steps × num_envs = {self.n_steps * self.num_envs}; lower it")
        if self.clip_range <= 0 or (self.clip_range_vf is not None and self.clip_range_vf <= 0):
            raise ConfigError("clip_range (and clip_range_vf if set) must be > 0; e.g. 0.2")
        if self.lr <= 0:
            raise ConfigError(f"lr must be > 0, got {self.lr}")
        if self.max_grad_norm is not None and self.max_grad_norm <= 0:
            raise ConfigError("max_grad_norm must be > 0 or null (no clipping)")
        if self.eval_every < 0:
            raise ConfigError("eval_every must be >= 0 (0: evaluate at the end only)")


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


def train(cfg: Config, run: Run) -> dict[str, Any]:
    with flush_denormals():  # Adam's second moments decay into slow denormal floats
        return _train(cfg, run)


def _train(cfg: Config, run: Run) -> dict[str, Any]:
    seed_everything(cfg.seed)
    envs = make_vec_env(cfg.env, cfg.num_envs, cfg.env_kwargs)
    info = space_info(envs.single_observation_space, envs.single_action_space, cfg.env)
    policy = make_policy(info, cfg.hidden, cfg.activation, cfg.log_std_init, cfg.ortho_init)
    value = make_value(info.obs_dim, cfg.hidden, cfg.activation, cfg.ortho_init)
    # one flat tensor and a fused step: a few kernels per update instead of a few per tensor
    params = FlatParameters([policy, value])
    opt = torch.optim.Adam([params.param], lr=cfg.lr, eps=1e-5, fused=True)
    gen = torch.Generator().manual_seed(cfg.seed)
    collector = Collector(envs, info, cfg.seed, cfg.normalize_obs, cfg.normalize_reward, cfg.gamma)

    step, iteration = run.start_step, 0
    if run.resume_state is not None:
        s = run.resume_state
        policy.load_state_dict(s["policy"])
        value.load_state_dict(s["value"])
        opt.load_state_dict(params.optimizer_state(s["opt"]))
        gen.set_state(s["generator"])
        collector.load_state_dict(s["collector"])
        iteration = s["iteration"]

    def state() -> dict[str, Any]:
        return {"policy": policy.state_dict(), "value": value.state_dict(),
                "opt": opt.state_dict(), "generator": gen.get_state(),
                "collector": collector.state_dict(), "iteration": iteration,
                "space": info._asdict()}

    # a resumed run starts fresh episodes: weights, optimiser, normalisers and RNG continue,
    # the envs' mid-episode states (not storable) do not
    collector.reset(iteration)
    progress = run.progress(cfg.total_steps, "ppo")
    last_log = last_ckpt = last_eval = step
    returns: list[float] = []
    lengths: list[int] = []
    t0, steps0 = time.perf_counter(), step
    while step < cfg.total_steps:
        remaining = 1.0 - step / cfg.total_steps  # linear annealing factor, 1 → 0
        if cfg.anneal_lr:
            for group in opt.param_groups:
                group["lr"] = cfg.lr * remaining
        clip = cfg.clip_range * remaining if cfg.anneal_clip else cfg.clip_range
        ro = collector.collect(policy, value, cfg.n_steps, gen, complete_episodes=False)
        step += ro.rew.numel()
        iteration += 1
        metrics = update(cfg, ro, policy, value, opt, params, clip, gen)
        for ret, length in collector.pop_episodes():
            returns.append(ret)
            lengths.append(length)
        if step - last_log >= cfg.log_every or step >= cfg.total_steps:
            last_log = step
            if returns:
                metrics["train/episode_return"] = torch.tensor(returns).mean()
                metrics["train/episode_length"] = torch.tensor(lengths, dtype=torch.float).mean()
                returns, lengths = [], []
            metrics["train/lr"] = opt.param_groups[0]["lr"]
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
    return summary | evaluate_and_log(cfg, run, step, policy, info, collector)



def load_policy(payload: dict[str, Any], device: str = "cpu") -> Policy:
    """Deterministic policy (argmax / clipped mean) from a ppo checkpoint."""
    cfg, s = payload["config"], payload["state"]
    info = SpaceInfo(**s["space"])
    policy = make_policy(info, tuple(cfg["hidden"]), cfg["activation"], cfg["log_std_init"],
                         ortho_init=False)
    policy.load_state_dict(s["policy"])
    return deterministic_policy(policy, info, rms_from_state(s["collector"]["obs_rms"]))
