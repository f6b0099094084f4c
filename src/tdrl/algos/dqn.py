"""Deep Q-Network (Mnih et al. 2013, "Playing Atari with Deep RL"; Mnih et al. 2015, Nature).

Lecture: collect D = {(s_i, a_i, r_i, s'_i)} in a replay buffer, then
    TD target   y_i = r_i + γ (1 − terminated_i) max_a' Q_φ⁻(s'_i, a')
    loss        L(φ) = (1/N) Σ_i (Q_φ(s_i, a_i) − y_i)²,   φ ← φ − α ∇_φ L(φ)
    target net  φ⁻ ← φ every C updates (or Polyak φ⁻ ← (1 − τ) φ⁻ + τ φ every update)
Switches beyond the lecture (all off by default, as in the 2013/2015 papers):
    double      y = r + γ Q_φ⁻(s', argmax_a' Q_φ(s', a'))            (van Hasselt et al. 2016)
    dueling     Q(s, a) = V(s) + A(s, a) − mean_a' A(s, a')          (Wang et al. 2016)
    n_step      y = Σ_{k<m} γ^k r_{t+k} + γ^m max_a' Q_φ⁻(s_{t+m}, a') (Sutton & Barto §7.1)
    prioritized P(i) ∝ (|δ_i| + ε)^α, loss weighted by (N P(i))^−β   (Schaul et al. 2016)
Termination stops bootstrapping; truncation (time limit) bootstraps from the true final s'.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tdrl import checkpoint
from tdrl.atari import atari_wrappers, base_env_kwargs, is_atari, make_atari_env
from tdrl.config import check_run_settings, from_dict, to_dict
from tdrl.envs import make_env
from tdrl.envs.vector import finished_episodes, make_vec_env, real_next_obs
from tdrl.errors import ConfigError, UserError
from tdrl.evaluation import Policy, evaluate_policy
from tdrl.nets import mlp, polyak_update
from tdrl.optim import apply_gradients, clip_grad_norm
from tdrl.replay import FrameReplay, PrioritizedSampler, Sample, UniformSampler, VectorReplay
from tdrl.run import Run
from tdrl.utils import flush_denormals, resolve_device, rng_state, seed_everything, set_rng_state

# ---- the math ----------------------------------------------------------------------------


def td_target(rew: torch.Tensor, terminated: torch.Tensor, discount: torch.Tensor,
              next_q_target: torch.Tensor, next_q_online: torch.Tensor | None = None
              ) -> torch.Tensor:
    """y = r + γ^m (1 − terminated) max_a' Q_φ⁻(s', a'); Double DQN evaluates φ's argmax with φ⁻.

    rew, terminated, discount: (B,); next_q_*: (B, A). `discount` is γ (γ^m for n-step).
    """
    if next_q_online is None:
        next_v = next_q_target.max(dim=1).values
    else:  # the online net picks a', the target net values it (decouples selection from value)
        next_v = next_q_target.gather(1, next_q_online.argmax(dim=1, keepdim=True)).squeeze(1)
    return rew + discount * (1.0 - terminated) * next_v


def dqn_loss(q_sa: torch.Tensor, y: torch.Tensor, weights: torch.Tensor | None,
             kind: str) -> torch.Tensor:
    """(1/N) Σ w_i ℓ(Q_φ(s_i, a_i) − y_i); ℓ = square (lecture) or Huber (2015's error clipping).

    `weights` None means w_i = 1 (uniform replay): the same mean without a multiply by ones.
    """
    reduction = "mean" if weights is None else "none"
    if kind == "mse":
        per_sample = F.mse_loss(q_sa, y, reduction=reduction)
    else:  # Huber with δ = 1: quadratic in |δ| ≤ 1, linear beyond, i.e. the gradient is clipped
        per_sample = F.smooth_l1_loss(q_sa, y, reduction=reduction, beta=1.0)
    return per_sample if weights is None else (weights * per_sample).mean()


def targets(q_net: nn.Module, target_net: nn.Module, sample: Sample, double: bool
            ) -> torch.Tensor:
    """y for a sample: max over Q_φ⁻(s', ·), or Double DQN's φ-argmax valued by φ⁻."""
    b = sample.batch
    with torch.no_grad():
        next_q_target = target_net(b.next_obs)  # (B, A)
        next_q_online = q_net(b.next_obs) if double else None
        return td_target(b.rew, b.terminated, sample.discount, next_q_target, next_q_online)


def update(q_net: nn.Module, target_net: nn.Module, optimizer: torch.optim.Optimizer,
           sample: Sample, cfg: Config, y: torch.Tensor | None = None
           ) -> dict[str, torch.Tensor]:
    """One gradient step on the DQN loss; returns detached tensors (no host sync here).

    `y` may be passed in when it was computed for several minibatches at once (same φ⁻).
    """
    b = sample.batch
    if y is None:
        y = targets(q_net, target_net, sample, cfg.double)
    act = b.act.long().view(-1, 1)  # (B, 1)
    params = optimizer.param_groups[0]["params"]
    layers = getattr(q_net, "relu_mlp", None)
    if layers is not None and len(params) == 2 * len(layers) and params[0] is layers[0].weight:
        loss, q_sa, grads = mlp_loss_and_grads(layers, b.obs, act, y, sample.weights, cfg.loss)
    else:
        q_sa = q_net(b.obs).gather(1, act).squeeze(1)  # Q_φ(s_i, a_i), (B,)
        loss = dqn_loss(q_sa, y, sample.weights, cfg.loss)
        grads = list(torch.autograd.grad(loss, params))  # ∇_φ L; φ⁻ and s take no part
    grad_norm = (clip_grad_norm(grads, cfg.max_grad_norm) if cfg.max_grad_norm is not None
                 else torch.zeros(()))
    apply_gradients(optimizer, grads)
    metrics = {"loss/td": loss.detach(), "debug/q_mean": q_sa.detach().mean(),
               "debug/grad_norm": grad_norm}
    if sample.weights is not None:  # prioritised replay's new priorities |δ_i|
        metrics["td_abs"] = (q_sa.detach() - y).abs()
    return metrics


def mlp_loss_and_grads(layers: list[nn.Linear], obs: torch.Tensor, act: torch.Tensor,
                       y: torch.Tensor, weights: torch.Tensor | None, kind: str
                       ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
    """(L(φ), Q_φ(s_i, a_i), ∇_φ L) for a ReLU MLP Q-network, backpropagation written out.

    Forward h_0 = s, h_k = relu(W_k h_{k−1} + b_k), Q = W_L h_{L−1} + b_L. With δ_L = ∂L/∂Q,
    which is nonzero only in column a_i, where it is w_i ℓ'(Q_φ(s_i, a_i) − y_i) / N:
        ∂L/∂W_k = δ_kᵀ h_{k−1},   ∂L/∂b_k = Σ_i δ_k,i,   δ_{k−1} = δ_k W_k ⊙ [h_{k−1} > 0].
    The same numbers as autograd (tests/test_dqn_math.py), in ~2/3 of the time: at batch 64
    autograd's graph bookkeeping costs about as much as the matrix products themselves.
    """
    with torch.no_grad():
        h = [obs.float()]  # h_0 .. h_{L−1}, then Q
        for k, layer in enumerate(layers):
            z = torch.addmm(layer.bias, h[-1], layer.weight.t())
            h.append(z.relu_() if k < len(layers) - 1 else z)
        q = h.pop()  # (B, A)
        q_sa = q.gather(1, act).squeeze(1)  # (B,)
        loss = dqn_loss(q_sa, y, weights, kind)
        td = q_sa - y
        dl = td.clamp(-1.0, 1.0) if kind == "huber" else 2.0 * td  # ℓ'(δ): Huber's is clipped
        if weights is not None:
            dl = dl * weights
        delta = torch.zeros_like(q).scatter_(1, act, (dl / len(td)).unsqueeze(1))  # (B, A)
        grads: list[torch.Tensor] = []
        for k in range(len(layers) - 1, -1, -1):
            grads[:0] = [delta.t().mm(h[k]), delta.sum(0)]
            if k > 0:  # relu' = [h > 0]
                delta = delta.mm(layers[k].weight).masked_fill_(h[k] <= 0, 0.0)
    return loss, q_sa, grads


def linear_schedule(start: float, end: float, duration: float, step: int) -> float:
    """Linear from `start` to `end` over `duration` steps, then flat (ε and PER's β)."""
    return start + (end - start) * min(step / max(duration, 1.0), 1.0)


# ---- networks ----------------------------------------------------------------------------


class QNetwork(nn.Module):
    """features(s) → head → Q(s, ·). The dueling head is two streams V(s), A(s, ·) of `hidden`."""

    def __init__(self, features: nn.Module, feature_dim: int, hidden: int, n_actions: int,
                 dueling: bool, scale: float = 1.0):
        super().__init__()
        self.features, self.dueling, self.scale = features, dueling, scale
        if dueling:
            self.value = mlp([feature_dim, hidden, 1])
            self.advantage = mlp([feature_dim, hidden, n_actions])
        else:
            self.head = mlp([feature_dim, hidden, n_actions])
        # Linear, ReLU, ..., Linear: `update` backpropagates it by hand, collection runs it in NumPy
        self.relu_mlp = None if dueling or scale != 1.0 else relu_mlp_layers(
            [*(features if isinstance(features, nn.Sequential) else [features]), *self.head])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.features(obs.float() * self.scale if self.scale != 1.0 else obs.float())
        if not self.dueling:
            return self.head(x)
        adv = self.advantage(x)  # the mean keeps V and A identifiable (Wang et al. eq. 9)
        return self.value(x) + adv - adv.mean(dim=1, keepdim=True)


def relu_mlp_layers(modules: list[nn.Module]) -> list[nn.Linear] | None:
    """The Linear layers if `modules` (Identity skipped) are Linear, ReLU, ..., Linear; else None."""
    seq = [m for m in modules if not isinstance(m, nn.Identity)]
    linears = seq[0::2]
    ok = (len(seq) % 2 == 1 and all(isinstance(m, nn.ReLU) for m in seq[1::2])
          and all(isinstance(m, nn.Linear) and m.bias is not None for m in linears))
    return linears if ok else None  # type: ignore[return-value]


def build_q_network(cfg: Config, obs_shape: tuple[int, ...], n_actions: int) -> QNetwork:
    kind = cfg.network if cfg.network != "auto" else ("mlp" if len(obs_shape) == 1 else "dqn2013")
    if kind == "mlp":
        if len(obs_shape) != 1:
            raise UserError(f"network 'mlp' needs vector observations, got shape {obs_shape}; "
                            f"use --network dqn2013")
        sizes = [obs_shape[0], *cfg.hidden_sizes]
        head_in = sizes[-2] if len(sizes) > 2 else obs_shape[0]
        # the last hidden layer sits in the head so that dueling can split it into two streams
        feats = mlp(sizes[:-1], output_activation=nn.ReLU) if len(sizes) > 2 else nn.Identity()
        return QNetwork(feats, head_in, cfg.hidden_sizes[-1], n_actions, cfg.dueling)
    if len(obs_shape) != 3:
        raise UserError(f"network '{kind}' needs (stack, 84, 84) images, got {obs_shape}")
    c = obs_shape[0]
    if kind == "dqn2013":  # Mnih et al. 2013: 16 8×8/4, 32 4×4/2, 256 ReLU, linear
        conv = nn.Sequential(nn.Conv2d(c, 16, 8, stride=4), nn.ReLU(),
                             nn.Conv2d(16, 32, 4, stride=2), nn.ReLU(), nn.Flatten())
        hidden = 256
    else:  # Nature 2015: 32 8×8/4, 64 4×4/2, 64 3×3/1, 512 ReLU, linear
        conv = nn.Sequential(nn.Conv2d(c, 32, 8, stride=4), nn.ReLU(),
                             nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
                             nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(), nn.Flatten())
        hidden = 512
    with torch.no_grad():
        dim = conv(torch.zeros(1, *obs_shape)).shape[1]
    return QNetwork(conv, dim, hidden, n_actions, cfg.dueling, scale=1.0 / 255.0)


# ---- config ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Config:
    env: str = "CartPole-v1"
    """Gymnasium id: vector or ALE/ image observations, Discrete actions."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments for gymnasium.make (Atari: repeat_action_probability, default 0)."""
    seed: int = 0
    """Seed of networks, exploration, replay sampling and env resets."""
    total_steps: int = 100_000
    """Environment steps to learn from (summed over envs; Atari: agent steps = 4 frames)."""
    gamma: float = 0.99
    """Discount factor γ."""
    lr: float = 2.5e-4
    """Learning rate α (2015: 0.00025)."""
    lr_end: float | None = None
    """Anneal α linearly from lr to this over total_steps (the zoo's `lin_` schedules); null: constant."""
    optimizer: Literal["adam", "rmsprop"] = "adam"
    """adam (the zoo's presets) or rmsprop (the papers; 2015: momentum-free, ε=0.01, ρ=0.95)."""
    batch_size: int = 32
    """Minibatch size N (both papers: 32)."""
    buffer_size: int = 100_000
    """Replay capacity in transitions (papers: 1M; needs ~7.1 GB for Atari frames)."""
    learning_starts: int = 1_000
    """Env steps of uniformly random acting before the first update (2015: 50,000)."""
    train_freq: int = 4
    """Update every k env steps (2015: 4)."""
    gradient_steps: int = 1
    """Gradient steps g per update round."""
    target_update_interval: int = 1_000
    """Hard copy φ⁻ ← φ every C gradient steps (2015: 10,000 agent steps = 2,500 updates)."""
    tau: float = 1.0
    """1: hard copy every C updates; < 1: Polyak φ⁻ ← (1 − τ) φ⁻ + τ φ every C updates."""
    eps_start: float = 1.0
    """Initial ε of ε-greedy acting."""
    eps_end: float = 0.05
    """Final ε (2013/2015: 0.1)."""
    exploration_fraction: float = 0.1
    """Fraction of total_steps over which ε decays linearly."""
    loss: Literal["huber", "mse"] = "huber"
    """mse: the lecture's squared error; huber: the 2015 paper's error clipping to [−1, 1]."""
    max_grad_norm: float | None = 10.0
    """Clip the gradient's global L2 norm to this (null: no clipping)."""
    network: Literal["auto", "mlp", "dqn2013", "nature2015"] = "auto"
    """auto: mlp for vector observations, the 2013 network for Atari."""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the MLP."""
    double: bool = False
    """Double DQN target: argmax by the online net, value by the target net."""
    dueling: bool = False
    """Dueling head: Q = V + A − mean A."""
    n_step: int = 1
    """n-step returns (1: the papers' one-step target)."""
    prioritized: bool = False
    """Proportional prioritised replay with a sum-tree."""
    per_alpha: float = 0.6
    """Priority exponent α (Schaul et al.: 0.6)."""
    per_beta_start: float = 0.4
    """Initial importance-sampling exponent β, annealed linearly to 1 over total_steps."""
    per_eps: float = 1e-6
    """Added to |δ| so every transition keeps a nonzero priority."""
    noop_max: int = 30
    """Atari: up to this many no-op actions at reset."""
    frame_skip: int = 4
    """Atari: action repeat, max-pooled over the last two frames."""
    frame_stack: int = 4
    """Atari: frames stacked into one observation."""
    episodic_life: bool = True
    """Atari training: a lost life is terminal for learning (evaluation plays whole games)."""
    clip_rewards: bool = True
    """Atari training: rewards clipped to their sign (evaluation reports the real score)."""
    eval_every: int = 0
    """Greedy evaluation every this many env steps (0: only at the end)."""
    save_best: bool = True
    """Keep checkpoints/best.pt: the policy of the best evaluation so far (SB3's EvalCallback
    best_model); `tdrl eval RUN --checkpoint RUN/checkpoints/best.pt` evaluates it."""
    save_buffer: bool = True
    """Put the replay buffer into checkpoints (exact resume; large for Atari)."""
    device: str = "cpu"
    """Torch device: cpu, cuda, cuda:N or auto."""
    num_envs: int = 1
    """Parallel envs for collection (tdrl.envs.vector.make_vec_env)."""
    eval_episodes: int = 10
    """Greedy episodes (Atari: whole games) at each evaluation."""
    log_every: int = 1_000
    """Log metrics every this many env steps."""
    checkpoint_every: int = 50_000
    """Checkpoint every this many env steps (0: only at the end)."""
    threads: int = 1
    """Torch intra-op threads (0 keeps torch's default)."""

    def __post_init__(self) -> None:
        check_run_settings(self)
        if not 0.0 <= self.gamma <= 1.0:
            raise ConfigError(f"gamma must be in [0, 1], got {self.gamma}")
        for name in ("batch_size", "buffer_size", "train_freq", "gradient_steps",
                     "target_update_interval", "n_step", "frame_stack", "frame_skip"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}; "
                                  f"pass --{name.replace('_', '-')} 1 or more")
        if not 0.0 < self.tau <= 1.0:
            raise ConfigError(f"tau must be in (0, 1], got {self.tau}; 1 means a hard copy")
        for name in ("eps_start", "eps_end", "exploration_fraction", "per_alpha",
                     "per_beta_start"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.lr <= 0:
            raise ConfigError(f"lr must be > 0, got {self.lr}; try --lr 1e-4")
        if self.lr_end is not None and not 0.0 <= self.lr_end <= self.lr:
            raise ConfigError(f"lr_end must be in [0, lr] = [0, {self.lr}], got {self.lr_end}")
        if self.max_grad_norm is not None and self.max_grad_norm <= 0:
            raise ConfigError("max_grad_norm must be > 0; pass null to switch clipping off")
        if not self.hidden_sizes:
            raise ConfigError("hidden_sizes needs at least one layer, e.g. --hidden-sizes 64,64")
        if self.buffer_size < self.batch_size:
            raise ConfigError(f"buffer_size ({self.buffer_size}) must be >= batch_size "
                              f"({self.batch_size})")


# ---- environments ------------------------------------------------------------------------


def make_train_envs(cfg: Config) -> gym.vector.VectorEnv:
    if is_atari(cfg.env):
        wrappers = atari_wrappers(True, cfg.noop_max, cfg.frame_skip, cfg.frame_stack,
                                  cfg.episodic_life, cfg.clip_rewards)
        return make_vec_env(cfg.env, cfg.num_envs, base_env_kwargs(cfg.env_kwargs), wrappers)
    return make_vec_env(cfg.env, cfg.num_envs, cfg.env_kwargs)


def make_eval_env(cfg: Config, render_mode: str | None = None, **kwargs: Any) -> gym.Env:
    """Atari: whole games, real (unclipped) score; otherwise the plain env."""
    kwargs = {**cfg.env_kwargs, **kwargs}
    if is_atari(cfg.env):
        return make_atari_env(cfg.env, training=False, render_mode=render_mode,
                              noop_max=cfg.noop_max, frame_skip=cfg.frame_skip,
                              frame_stack=cfg.frame_stack, **kwargs)
    return make_env(cfg.env, render_mode=render_mode, **kwargs)


def _spaces(envs: gym.vector.VectorEnv, env_id: str) -> tuple[tuple[int, ...], int, np.dtype]:
    obs_space, act_space = envs.single_observation_space, envs.single_action_space
    if not isinstance(act_space, gym.spaces.Discrete):
        raise UserError(f"DQN needs Discrete actions; '{env_id}' has {act_space}: use sac or td3")
    if not isinstance(obs_space, gym.spaces.Box):
        raise UserError(f"DQN needs Box observations; '{env_id}' has {obs_space}: use q_learning")
    return tuple(obs_space.shape), int(act_space.n), obs_space.dtype


# ---- the loop ----------------------------------------------------------------------------


def greedy_actions(q_net: nn.Module, obs: np.ndarray, device: torch.device) -> np.ndarray:
    with torch.no_grad():
        return q_net(torch.as_tensor(obs, device=device)).argmax(dim=1).cpu().numpy()


def acting_policy(q_net: QNetwork, device: torch.device) -> Callable[[np.ndarray], np.ndarray]:
    """argmax_a Q_φ(s, a) for collection, one env step at a time.

    A plain MLP on the CPU runs in NumPy on views of φ's own storage (the optimiser updates φ in
    place, so the views always hold the current φ): ~10 µs per step against ~45 µs through
    torch's dispatcher for the same 3 matrix products. Other networks go through torch.
    """
    layers = q_net.relu_mlp
    if device.type != "cpu" or layers is None:
        return lambda obs: greedy_actions(q_net, obs, device)
    # (W_kᵀ, b_k) as views: no copy, and always the current φ
    ops = [(m.weight.detach().numpy().T, m.bias.detach().numpy()) for m in layers]

    def act(obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)  # (N, obs_dim)
        for k, (w_t, b) in enumerate(ops):
            x = x @ w_t + b
            if k < len(ops) - 1:
                x = np.maximum(x, 0.0)
        return x.argmax(axis=1)

    return act


def game_scores(infos: dict[str, Any]) -> list[float]:
    """Real scores of the Atari games that ended this step (SAME_STEP: in `final_info`)."""
    final = infos.get("final_info", {})
    if "_game_score" not in final:
        return []
    return [float(x) for x in final["game_score"][final["_game_score"]]]


def collect(envs: gym.vector.VectorEnv, memory: FrameReplay | VectorReplay,
            sampler: UniformSampler | PrioritizedSampler, obs: np.ndarray,
            act: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
    """Step all envs once and store (s, a, r, s', terminated) with the true s' at episode ends.

    SAME_STEP autoreset: the step that ends an episode already returns the next episode's first
    observation, so no fake "reset transition" is ever produced.
    """
    next_obs, rew, terminated, truncated, infos = envs.step(act)
    real_next = real_next_obs(next_obs, infos)  # truncation bootstraps from the true s'
    if isinstance(memory, FrameReplay):
        slots, is_tr = memory.add(act, rew, real_next, terminated, truncated, next_obs)
    else:
        slots, is_tr = memory.add(obs, act, rew, real_next, terminated, truncated)
    sampler.added(slots, is_tr)
    return next_obs, infos


def train(cfg: Config, run: Run) -> dict[str, Any]:
    with flush_denormals():  # Adam's second moments decay into slow denormal floats
        return _train(cfg, run)


def _train(cfg: Config, run: Run) -> dict[str, Any]:
    device = resolve_device(cfg.device)
    rng = seed_everything(cfg.seed)
    envs = make_train_envs(cfg)
    obs_shape, n_actions, obs_dtype = _spaces(envs, cfg.env)
    images = len(obs_shape) == 3
    q_net = build_q_network(cfg, obs_shape, n_actions).to(device)
    target_net = build_q_network(cfg, obs_shape, n_actions).to(device)
    target_net.load_state_dict(q_net.state_dict())
    target_net.requires_grad_(False)
    optimizer = _optimizer(cfg, q_net)
    memory: FrameReplay | VectorReplay
    if images:
        memory = FrameReplay(cfg.buffer_size, cfg.num_envs, obs_shape[1:], obs_shape[0],
                             device=device)
    else:
        memory = VectorReplay(cfg.buffer_size, cfg.num_envs, obs_shape, obs_dtype, device=device)
    memory.n_step = cfg.n_step
    sampler: UniformSampler | PrioritizedSampler = (
        PrioritizedSampler(memory, cfg.per_alpha, cfg.per_beta_start, cfg.per_eps, seed=cfg.seed)
        if cfg.prioritized else UniformSampler(memory, seed=cfg.seed))

    step, updates = run.start_step, 0
    state = run.resume_state
    if state is not None:
        q_net.load_state_dict(state["q_net"])
        target_net.load_state_dict(state["target_net"])
        optimizer.load_state_dict(state["optimizer"])
        if "memory" in state:
            memory.load_state_dict(state["memory"])
            sampler.load_state_dict(state["sampler"])
        updates = int(state["updates"])
        set_rng_state(rng, state["rng"])
        torch.set_rng_state(state["torch_rng"])
    # D starts empty without a saved buffer: refill it for learning_starts steps before updates
    learn_from = cfg.learning_starts if state is None or "memory" in state else (
        run.start_step + max(cfg.learning_starts, cfg.batch_size))
    # a resumed run restarts its envs: pending episodes end there as truncations
    obs, _ = envs.reset(seed=int(rng.integers(2**31)) if state else cfg.seed)
    envs.action_space.seed(int(rng.integers(2**31)))
    if isinstance(memory, FrameReplay):
        memory.reset(obs)
    elif state is not None:
        memory.break_episodes()

    act_greedy = acting_policy(q_net, device)
    progress = run.progress(cfg.total_steps, "dqn")
    recent: list[tuple[float, int]] = []
    scores: list[float] = []
    metrics: dict[str, Any] = {}
    explore_steps = cfg.exploration_fraction * cfg.total_steps
    last_log, last_ckpt, last_eval = step, step, step
    t0, cpu0, step0 = time.perf_counter(), time.process_time(), step
    summary: dict[str, Any] = {}
    while step < cfg.total_steps:
        eps = linear_schedule(cfg.eps_start, cfg.eps_end, explore_steps, step)
        if step < cfg.learning_starts:  # fill D with a uniformly random policy first
            act = envs.action_space.sample()
        else:
            explore = rng.random(cfg.num_envs) < eps
            act = (rng.integers(n_actions, size=cfg.num_envs) if explore.all()
                   else np.where(explore, rng.integers(n_actions, size=cfg.num_envs),
                                 act_greedy(obs)))
        obs, infos = collect(envs, memory, sampler, obs, act)
        prev, step = step, step + cfg.num_envs
        recent += finished_episodes(infos)
        scores += game_scores(infos)

        rounds = step // cfg.train_freq - prev // cfg.train_freq
        if step > learn_from and rounds > 0:
            if isinstance(sampler, PrioritizedSampler):
                sampler.beta = linear_schedule(cfg.per_beta_start, 1.0, cfg.total_steps, step)
            if cfg.lr_end is not None:  # set before each round, as SB3 does for its schedules
                optimizer.param_groups[0]["lr"] = linear_schedule(cfg.lr, cfg.lr_end,
                                                                  cfg.total_steps, step)
            metrics = _train_round(q_net, target_net, optimizer, sampler, cfg,
                                   rounds * cfg.gradient_steps, updates)
            updates += rounds * cfg.gradient_steps

        if step - last_log >= cfg.log_every:
            last_log = step
            out = {k: v for k, v in metrics.items() if k != "td_abs"}
            out |= {"train/epsilon": eps, "charts/sps": (step - step0) / (time.perf_counter() - t0)}
            if recent:
                out["train/episode_return"] = float(np.mean([r for r, _ in recent]))
                out["train/episode_length"] = float(np.mean([n for _, n in recent]))
                recent = []
            if scores:
                out["train/game_score"] = float(np.mean(scores))
                scores = []
            run.log(step, out)
        if cfg.eval_every and step - last_eval >= cfg.eval_every:
            last_eval = step
            summary = _evaluate(cfg, run, q_net, device, step)
            _keep_best(cfg, run, q_net, step, summary, obs_shape, n_actions)
        progress.update(step, ret=run.last_logged.get("train/episode_return", 0.0))
        if cfg.checkpoint_every and step - last_ckpt >= cfg.checkpoint_every:
            last_ckpt = step
            run.save_checkpoint(step, _state(cfg, q_net, target_net, optimizer, memory, sampler,
                                             updates, rng, obs_shape, n_actions))
    progress.close()
    envs.close()
    sps = (step - step0) / (time.perf_counter() - t0)
    cpu_sps = (step - step0) / max(time.process_time() - cpu0, 1e-9)  # steps per CPU second
    run.save_checkpoint(step, _state(cfg, q_net, target_net, optimizer, memory, sampler, updates,
                                     rng, obs_shape, n_actions))
    if cfg.eval_episodes and (not cfg.eval_every or last_eval != step):
        summary = _evaluate(cfg, run, q_net, device, step)
        _keep_best(cfg, run, q_net, step, summary, obs_shape, n_actions)
    return {"steps": step, "updates": updates, "sps": sps, "cpu_sps": cpu_sps, **summary,
            **_best_summary(run)}


def _train_round(q_net: nn.Module, target_net: nn.Module, optimizer: torch.optim.Optimizer,
                 sampler: UniformSampler | PrioritizedSampler, cfg: Config, n_updates: int,
                 updates: int) -> dict[str, torch.Tensor]:
    """`n_updates` gradient steps; the target net is refreshed every C of them."""
    uniform = isinstance(sampler, UniformSampler)
    if uniform:  # D does not change during a round: draw all minibatches at once (fewer ops)
        big = sampler.sample(n_updates * cfg.batch_size, cfg.gamma, cfg.n_step)
        chunks = list(zip(*(t.split(cfg.batch_size) for t in (*big.batch, big.discount, big.idx)),
                          strict=True))
    metrics: dict[str, torch.Tensor] = {}
    segment: list[torch.Tensor] = []
    for i in range(n_updates):
        y = None
        if uniform:
            *fields, discount, idx = chunks[i]
            sample = Sample(type(big.batch)(*fields), discount, None, idx)
            if not segment:  # φ⁻ is fixed until the next copy: one forward for all its batches
                segment = _segment_targets(target_net, big, i, n_updates, updates, cfg)
            y = segment.pop(0)
            if cfg.double:  # φ changes every update: its argmax is taken per minibatch
                with torch.no_grad():
                    y = td_target(sample.batch.rew, sample.batch.terminated, discount, y,
                                  q_net(sample.batch.next_obs))
        else:
            sample = sampler.sample(cfg.batch_size, cfg.gamma, cfg.n_step)
        metrics = update(q_net, target_net, optimizer, sample, cfg, y)
        if "td_abs" in metrics:
            sampler.update_priorities(sample.idx, metrics["td_abs"])
        if (updates + i + 1) % cfg.target_update_interval == 0:
            if cfg.tau == 1.0:  # φ⁻ ← φ
                with torch.no_grad():
                    torch._foreach_copy_(list(target_net.parameters()),
                                         list(q_net.parameters()))
            else:
                polyak_update(target_net, q_net, rho=1.0 - cfg.tau)
    return metrics


_TARGET_ROWS = 1024


def _segment_targets(target_net: nn.Module, big: Sample, start: int, n_updates: int,
                     updates: int, cfg: Config) -> list[torch.Tensor]:
    """y of minibatches start.. up to the next target copy (exact: φ⁻ does not change there)
    or _TARGET_ROWS rows;
    for Double DQN Q_φ⁻(s', ·) instead, which y needs with φ's argmax of that update."""
    to_copy = cfg.target_update_interval - (updates + start) % cfg.target_update_interval
    # at most ~1k rows per forward: their activations (1k × 256 floats = 1 MB) stay in cache, and
    # measured ~15% less time per update than one forward over all 8,192 rows of a round
    end = min(n_updates, start + to_copy, start + max(1, _TARGET_ROWS // cfg.batch_size))
    lo, hi = start * cfg.batch_size, end * cfg.batch_size
    b = big.batch
    with torch.no_grad():
        next_q_target = target_net(b.next_obs[lo:hi])  # (segment B, A)
        if cfg.double:
            return list(next_q_target.split(cfg.batch_size))
        y = td_target(b.rew[lo:hi], b.terminated[lo:hi], big.discount[lo:hi], next_q_target)
    return list(y.split(cfg.batch_size))


def _optimizer(cfg: Config, q_net: nn.Module) -> torch.optim.Optimizer:
    if cfg.optimizer == "rmsprop":  # Nature 2015: squared-gradient momentum 0.95, min sq. 0.01
        return torch.optim.RMSprop(q_net.parameters(), lr=cfg.lr, alpha=0.95, eps=0.01,
                                   centered=True, foreach=True)
    try:
        return torch.optim.Adam(q_net.parameters(), lr=cfg.lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(q_net.parameters(), lr=cfg.lr, foreach=True)


def _evaluate(cfg: Config, run: Run, q_net: nn.Module, device: torch.device,
              step: int) -> dict[str, Any]:
    if not cfg.eval_episodes:
        return {}
    result = evaluate_policy(make_eval_env(cfg), _policy(q_net, device), cfg.eval_episodes,
                             seed=cfg.seed)
    run.log(step, {"eval/return_mean": result["return_mean"],
                   "eval/return_std": result["return_std"]})
    return {"eval_return_mean": result["return_mean"], "eval_return_std": result["return_std"]}


def _best_path(run: Run) -> Path:
    return run.checkpoint_dir / "best.pt"  # not step_*.pt: never pruned, never resumed from


def _best_summary(run: Run) -> dict[str, Any]:
    if not _best_path(run).exists():
        return {}
    best = checkpoint.load(_best_path(run))
    return {"best_eval_return_mean": best["state"]["eval_return_mean"], "best_eval_step": best["step"]}


def _keep_best(cfg: Config, run: Run, q_net: nn.Module, step: int, summary: dict[str, Any],
               obs_shape: tuple[int, ...], n_actions: int) -> None:
    """Write best.pt when this evaluation beats the best one so far (kept in best.pt itself)."""
    if not cfg.save_best or "eval_return_mean" not in summary:
        return
    previous = _best_summary(run).get("best_eval_return_mean", -float("inf"))
    if summary["eval_return_mean"] > previous:
        state = {"q_net": q_net.state_dict(), "obs_shape": list(obs_shape), "n_actions": n_actions,
                 "eval_return_mean": summary["eval_return_mean"]}
        checkpoint.save(_best_path(run), "dqn", step, state, to_dict(cfg))


def _state(cfg: Config, q_net: nn.Module, target_net: nn.Module,
           optimizer: torch.optim.Optimizer, memory: FrameReplay | VectorReplay,
           sampler: UniformSampler | PrioritizedSampler, updates: int, rng: np.random.Generator,
           obs_shape: tuple[int, ...], n_actions: int) -> dict[str, Any]:
    state: dict[str, Any] = {
        "q_net": q_net.state_dict(), "target_net": target_net.state_dict(),
        "optimizer": optimizer.state_dict(), "updates": updates, "rng": rng_state(rng),
        "torch_rng": torch.get_rng_state(), "obs_shape": list(obs_shape), "n_actions": n_actions}
    if cfg.save_buffer:
        state |= {"memory": memory.state_dict(), "sampler": sampler.state_dict()}
    return state


def _policy(q_net: nn.Module, device: torch.device) -> Policy:
    def policy(obs: Any) -> int:
        return int(greedy_actions(q_net, np.asarray(obs)[None], device)[0])

    return policy


def load_policy(payload: dict[str, Any], device: str = "cpu") -> Policy:
    """Greedy policy a = argmax_a Q_φ(s, a) from a checkpoint."""
    cfg = from_dict(Config, payload["config"], source="checkpoint config")
    state = payload["state"]
    q_net = build_q_network(cfg, tuple(int(d) for d in state["obs_shape"]), int(state["n_actions"]))
    q_net.load_state_dict(state["q_net"])
    q_net.eval()
    return _policy(q_net.to(device), torch.device(device))
