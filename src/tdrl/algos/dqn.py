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

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tdrl import fast
from tdrl.atari import atari_wrappers, base_env_kwargs, is_atari, make_atari_env
from tdrl.config import OffPolicyConfig, from_dict, run_defaults
from tdrl.encoders import DictEncoder, channels_last
from tdrl.envs import make_env
from tdrl.envs.dict_obs import ObsKey
from tdrl.envs.spaces import Spaces, check_spaces
from tdrl.envs.vector import make_vec_env
from tdrl.errors import ConfigError, UserError
from tdrl.evaluation import Policy
from tdrl.fast import apply_gradients, clip_grad_norm
from tdrl.loops import multiseed
from tdrl.loops.multiseed import StackedSampler, clip_grad_norm_per_seed
from tdrl.loops.offpolicy import train_offpolicy
from tdrl.nets import StackedLinear, StackedMLP, hard_update, mlp, polyak_update
from tdrl.policy import TrainedPolicy, epsilon_greedy
from tdrl.replay import FrameReplay, PrioritizedSampler, Sample, UniformSampler, VectorReplay
from tdrl.run import Run
from tdrl.utils import linear_schedule

# ---- the math ----------------------------------------------------------------------------


def td_target(rew: torch.Tensor, terminated: torch.Tensor, discount: torch.Tensor,
              next_q_target: torch.Tensor, next_q_online: torch.Tensor | None = None
              ) -> torch.Tensor:
    """y = r + γ^m (1 − terminated) max_a' Q_φ⁻(s', a'); Double DQN evaluates φ's argmax with φ⁻.

    rew, terminated, discount: (..., B); next_q_*: (..., B, A). `discount` is γ (γ^m for
    n-step). A leading dimension is one agent per seed (`StackedDQN`).
    """
    if next_q_online is None:
        next_v = next_q_target.max(dim=-1).values
    else:  # the online net picks a', the target net values it (decouples selection from value)
        next_v = next_q_target.gather(-1, next_q_online.argmax(dim=-1, keepdim=True)).squeeze(-1)
    return rew + discount * (1.0 - terminated) * next_v


def dqn_loss(q_sa: torch.Tensor, y: torch.Tensor, weights: torch.Tensor | None,
             kind: str) -> torch.Tensor:
    """(1/N) Σ w_i ℓ(Q_φ(s_i, a_i) − y_i); ℓ = square (lecture) or Huber (2015's error clipping).

    q_sa, y, weights: (..., B) → (...): one loss per seed (`StackedDQN`), whose sum is descended.
    `weights` None means w_i = 1 (uniform replay): the same mean without a multiply by ones.
    """
    if kind == "mse":
        per_sample = F.mse_loss(q_sa, y, reduction="none")
    else:  # Huber with δ = 1: quadratic in |δ| ≤ 1, linear beyond, i.e. the gradient is clipped
        per_sample = F.smooth_l1_loss(q_sa, y, reduction="none", beta=1.0)
    return (per_sample if weights is None else weights * per_sample).mean(dim=-1)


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
    With K seeds stacked (`StackedDQN`) every tensor has a leading seed dimension and the
    metrics are (K,): one loss, one gradient norm per seed.
    """
    b = sample.batch
    if y is None:
        y = targets(q_net, target_net, sample, cfg.double)
    act = b.act.long().unsqueeze(-1)  # (..., B, 1)
    params = optimizer.param_groups[0]["params"]
    layers = getattr(q_net, "relu_mlp", None)
    if layers is not None and len(params) == 2 * len(layers) and params[0] is layers[0].weight:
        loss, q_sa, grads = fast.mlp_loss_and_grads(layers, b.obs, act, y, sample.weights,
                                                     cfg.loss, dqn_loss)
    else:
        q_sa = q_net(b.obs).gather(-1, act).squeeze(-1)  # Q_φ(s_i, a_i), (..., B)
        loss = dqn_loss(q_sa, y, sample.weights, cfg.loss)  # (...)
        # ∇_φ L; φ⁻ and s take no part; stacked seeds share no parameter, so the sum of their
        # losses gives each seed its own gradient
        grads = list(torch.autograd.grad(loss.sum(), params))
    # the global norm is each agent's own: clipped per seed, never over all seeds together
    clip = clip_grad_norm if loss.dim() == 0 else clip_grad_norm_per_seed
    grad_norm = (clip(grads, cfg.max_grad_norm) if cfg.max_grad_norm is not None
                 else torch.zeros(loss.shape))
    apply_gradients(optimizer, grads)  # Adam is elementwise: K seeds' optimisers in one
    metrics = {"loss/td": loss.detach(), "debug/q_mean": q_sa.detach().mean(dim=-1),
               "debug/grad_norm": grad_norm}
    if sample.weights is not None:  # prioritised replay's new priorities |δ_i|
        metrics["td_abs"] = (q_sa.detach() - y).abs()
    return metrics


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
        x = obs.float() * self.scale if self.scale != 1.0 else obs.float()
        x = self.features(channels_last(x) if x.dim() == 4 else x)  # frames: oneDNN's layout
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


def build_q_network(cfg: Config, obs_shape: tuple[int, ...], n_actions: int,
                    keys: tuple[ObsKey, ...] = ()) -> QNetwork:
    """Q_φ for the env's observations: an MLP over vectors, the 2013 / Nature CNN over
    (stack, 84, 84) frames, or for a packed Dict with image keys (`keys`) a CNN per image key
    (`DictEncoder`) followed by the MLP."""
    if any(key.kind == "image" for key in keys):
        if cfg.network not in ("auto", "mlp"):
            raise UserError(f"network '{cfg.network}' takes (stack, 84, 84) frames; a Dict "
                            f"observation's image keys get their own CNN: use --network auto")
        encoder = DictEncoder(keys)
        feats = nn.Sequential(encoder, mlp([encoder.out_dim, *cfg.hidden_sizes[:-1]],
                                           output_activation=nn.ReLU))
        head_in = cfg.hidden_sizes[-2] if len(cfg.hidden_sizes) > 1 else encoder.out_dim
        return QNetwork(feats, head_in, cfg.hidden_sizes[-1], n_actions, cfg.dueling)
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
@run_defaults(batch_size=32, buffer_size=100_000, learning_starts=1_000)
class Config(OffPolicyConfig):
    lr: float = 2.5e-4
    """Learning rate α (2015: 0.00025)."""
    lr_end: float | None = None
    """Anneal α linearly from lr to this over total_steps (the zoo's `lin_` schedules); null: constant."""
    optimizer: Literal["adam", "rmsprop"] = "adam"
    """adam (the zoo's presets) or rmsprop (the papers; 2015: momentum-free, ε=0.01, ρ=0.95)."""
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

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("train_freq", "gradient_steps",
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


# ---- the agent the off-policy loop drives ------------------------------------------------


def greedy_actions(q_net: nn.Module, obs: np.ndarray, device: torch.device) -> np.ndarray:
    with torch.no_grad():
        return q_net(torch.as_tensor(obs, device=device)).argmax(dim=1).cpu().numpy()


class DQNAgent:
    """Q_φ, Q_φ⁻, the optimiser and the replay memory, as `tdrl.loops.offpolicy` drives them."""

    def __init__(self, cfg: Config, envs: gym.vector.VectorEnv, device: torch.device):
        self.cfg, self.device = cfg, device
        self.spaces = check_spaces(envs.single_observation_space, envs.single_action_space,
                                   "dqn", cfg.env, actions="discrete", observations="any")
        obs_shape = self.spaces.obs_shape
        keys, n_actions = self.spaces.obs_keys, self.spaces.act_dim
        self.q_net = build_q_network(cfg, obs_shape, n_actions, keys).to(device)
        self.target_net = build_q_network(cfg, obs_shape, n_actions, keys).to(device)
        self.target_net.load_state_dict(self.q_net.state_dict())
        self.target_net.requires_grad_(False)
        self.optimizer = _optimizer(cfg, self.q_net)
        self.memory: FrameReplay | VectorReplay
        if len(obs_shape) == 3:
            self.memory = FrameReplay(cfg.buffer_size, cfg.num_envs, obs_shape[1:], obs_shape[0],
                                      device=device)
        else:
            self.memory = VectorReplay(cfg.buffer_size, cfg.num_envs, obs_shape,
                                       np.dtype(self.spaces.obs_dtype), device=device)
        self.memory.n_step = cfg.n_step
        self.sampler: UniformSampler | PrioritizedSampler = (
            PrioritizedSampler(self.memory, cfg.per_alpha, cfg.per_beta_start, cfg.per_eps,
                               seed=cfg.seed)
            if cfg.prioritized else UniformSampler(self.memory, seed=cfg.seed))
        self.act_greedy = fast.numpy_greedy(self.q_net.relu_mlp, device) or (
            lambda obs: greedy_actions(self.q_net, obs, device))
        self.explore_steps = cfg.exploration_fraction * cfg.total_steps

    def epsilon(self, step: int) -> float:
        return linear_schedule(self.cfg.eps_start, self.cfg.eps_end, self.explore_steps, step)

    def random_actions(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.integers(self.spaces.act_dim, size=n)

    def explore(self, obs: np.ndarray, step: int, rng: np.random.Generator) -> np.ndarray:
        """ε-greedy: a uniform action with probability ε, else argmax_a Q_φ(s, a)."""
        n, n_actions = len(obs), self.spaces.act_dim
        explore = rng.random(n) < self.epsilon(step)
        if explore.all():
            return rng.integers(n_actions, size=n)
        return np.where(explore, rng.integers(n_actions, size=n), self.act_greedy(obs))

    def to_env(self, act: np.ndarray) -> np.ndarray:
        return act

    def store(self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
              terminated: np.ndarray, truncated: np.ndarray, reset_obs: np.ndarray) -> None:
        if isinstance(self.memory, FrameReplay):
            slots, is_tr = self.memory.add(act, rew, next_obs, terminated, truncated, reset_obs)
        else:
            slots, is_tr = self.memory.add(obs, act, rew, next_obs, terminated, truncated)
        self.sampler.added(slots, is_tr)

    def episode_reset(self, obs: np.ndarray) -> None:
        if isinstance(self.memory, FrameReplay):
            self.memory.restart(obs)
        else:  # episodes cut by a resume with several envs end as truncations (else a no-op)
            self.memory.break_episodes()

    def updates_due(self, step: int, prev: int, n_updates: int) -> int:
        # g gradient steps per round, one round every train_freq env steps; strictly after
        # learning_starts, as the papers' replay start
        if step <= self.cfg.learning_starts:
            return 0
        return (step // self.cfg.train_freq - prev // self.cfg.train_freq) * self.cfg.gradient_steps

    def update(self, n: int, step: int, n_updates: int) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        if isinstance(self.sampler, PrioritizedSampler):
            self.sampler.beta = linear_schedule(cfg.per_beta_start, 1.0, cfg.total_steps, step)
        _schedule_lr(self.optimizer, cfg, step)
        metrics = _train_round(self.q_net, self.target_net, self.optimizer, self.sampler, cfg,
                               n, n_updates)
        return metrics | {"train/epsilon": torch.tensor(self.epsilon(step))}

    def policy(self) -> Policy:
        return _policy(self.q_net, self.spaces, self.cfg.eps_end, self.device)

    def state_dict(self, with_buffer: bool) -> dict[str, Any]:
        state: dict[str, Any] = {
            "q_net": self.q_net.state_dict(), "target_net": self.target_net.state_dict(),
            "optimizer": self.optimizer.state_dict(), "spaces": self.spaces.as_state(),
            "with_buffer": with_buffer}
        if with_buffer:
            state |= {"memory": self.memory.state_dict(), "sampler": self.sampler.state_dict()}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.q_net.load_state_dict(state["q_net"])
        self.target_net.load_state_dict(state["target_net"])
        self.optimizer.load_state_dict(state["optimizer"])
        if "memory" in state:
            self.memory.load_state_dict(state["memory"])
            self.sampler.load_state_dict(state["sampler"])


def _schedule_lr(optimizer: torch.optim.Optimizer, cfg: Config, step: int) -> None:
    if cfg.lr_end is not None:  # set before each round, as SB3 does for its schedules
        optimizer.param_groups[0]["lr"] = linear_schedule(cfg.lr, cfg.lr_end, cfg.total_steps,
                                                          step)


def train(cfg: Config, run: Run) -> dict[str, Any]:
    return train_offpolicy(cfg, run, lambda envs, device: DQNAgent(cfg, envs, device),
                           make_envs=lambda: make_train_envs(cfg),
                           make_eval_env=lambda: make_eval_env(cfg),
                           update_every=cfg.train_freq)


# ---- many seeds in one process (`tdrl train dqn --seeds 0-7`) -----------------------------


class StackedQNetwork(nn.Module):
    """K seeds' MLP `QNetwork`s as one: QNetwork's parameter names with a leading seed dimension
    (seed k's state dict is the stacked one indexed by k), each Linear a `StackedLinear`, so
    every layer of all K networks is one batched product: (K, B, |S|) → (K, B, |A|)."""

    def __init__(self, nets: Sequence[QNetwork]):
        super().__init__()
        self.dueling = nets[0].dueling
        self.features = (StackedMLP([n.features for n in nets])  # type: ignore[misc]
                         if isinstance(nets[0].features, nn.Sequential) else nn.Identity())
        if self.dueling:
            self.value = StackedMLP([n.value for n in nets])
            self.advantage = StackedMLP([n.advantage for n in nets])
        else:
            self.head = StackedMLP([n.head for n in nets])
        # the stacked Linears of a plain ReLU MLP, in order: `update`'s hand-written backward
        self.relu_mlp = None if nets[0].relu_mlp is None else [
            m for m in (*self.features.children(), *self.head.children())
            if isinstance(m, StackedLinear)]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.features(obs.float())
        if not self.dueling:
            return self.head(x)
        adv = self.advantage(x)  # as QNetwork, the mean over each seed's own actions
        return self.value(x) + adv - adv.mean(dim=-1, keepdim=True)


def check_seeds(cfg: Config) -> None:
    """What `--seeds` does not stack, refused before any run dir exists."""
    if cfg.prioritized:
        raise UserError("--seeds samples each seed's replay uniformly; drop --prioritized, or "
                        "train prioritised replay one seed per process (--seed N)")
    frames = is_atari(cfg.env) or cfg.network in ("dqn2013", "nature2015")
    if not frames:  # a Dict observation's image keys would get CNNs too: look at the env
        envs = make_train_envs(cfg)  # Dict observations packed, as training sees them
        spaces = check_spaces(envs.single_observation_space, envs.single_action_space, "dqn",
                              cfg.env, actions="discrete", observations="any")
        envs.close()
        frames = len(spaces.obs_shape) != 1 or bool(spaces.image_keys)
    if frames:
        raise UserError(f"--seeds stacks MLP Q-networks over vector observations, not the "
                        f"CNNs of '{cfg.env}''s images; train one seed per process (--seed N) "
                        f"instead")


class StackedDQN:
    """K seeds' `DQNAgent`s learning as one (`tdrl.loops.multiseed`): Q_φ and Q_φ⁻ stacked, one
    optimiser over the stacked tensors (elementwise: K independent ones), each seed's
    minibatches from its own D by its own generator. The gradient step is `update` above with
    a leading seed dimension; each agent keeps its D, ε schedule and the single-seed state it
    checkpoints (`unstack`)."""

    def __init__(self, agents: Sequence[DQNAgent]):
        first = agents[0]
        self.agents, self.cfg, self.device = list(agents), first.cfg, first.device
        self.q_net = StackedQNetwork([a.q_net for a in agents])
        self.target_net = StackedQNetwork([a.target_net for a in agents]).requires_grad_(False)
        self.optimizer = _optimizer(self.cfg, self.q_net)
        # the seeds' optimiser moments and step (as created, or restored from their checkpoints)
        self.optimizer.load_state_dict(
            multiseed.stack_states([a.optimizer.state_dict() for a in agents]))
        self.sampler = multiseed.StackedSampler([a.sampler for a in agents])  # type: ignore[misc]

    def explore(self, obs: Sequence[np.ndarray], step: int,
                rngs: Sequence[np.random.Generator]) -> list[np.ndarray]:
        """ε-greedy for every seed: seed k's coin and uniform action from its own generator, the
        draws `DQNAgent.explore` makes in its order; all seeds' argmax in one batched forward."""
        eps, n_actions = self.agents[0].epsilon(step), self.agents[0].spaces.act_dim
        coins = [rng.random(1) < eps for rng in rngs]
        uniform = [rng.integers(n_actions, size=1) for rng in rngs]
        if all(c.all() for c in coins):
            return uniform
        with torch.inference_mode():
            s = torch.as_tensor(np.stack(obs), device=self.device)  # (K, 1, |S|)
            greedy = self.q_net(s).argmax(dim=-1).cpu().numpy()  # (K, 1)
        return [np.where(c, u, g) for c, u, g in zip(coins, uniform, greedy, strict=True)]

    def update(self, n: int, step: int, n_updates: int) -> list[dict[str, torch.Tensor]]:
        """One round: n gradient steps of every seed, φ⁻ refreshed every C of them."""
        _schedule_lr(self.optimizer, self.cfg, step)
        metrics = _train_round(self.q_net, self.target_net, self.optimizer, self.sampler,
                               self.cfg, n, n_updates)
        eps = torch.tensor(self.agents[0].epsilon(step))
        return [{key: value[k] for key, value in metrics.items()} | {"train/epsilon": eps}
                for k in range(len(self.agents))]

    def unstack(self, k: int) -> None:
        agent = self.agents[k]
        for name in ("q_net", "target_net", "optimizer"):
            getattr(agent, name).load_state_dict(
                multiseed.unstack_state(getattr(self, name).state_dict(), k))


def train_seeds(cfgs: Sequence[Config], runs: Sequence[Run], group_dir: Path
                ) -> list[dict[str, Any]]:
    """`tdrl train dqn --seeds 0-7`: the seeds in one process, their Q-networks stacked."""
    group = multiseed.SeedGroup(lambda cfg, envs, device: DQNAgent(cfg, envs, device),
                                lambda agents: StackedDQN([a.base for a in agents]))
    return multiseed.train_group(cfgs, runs, group_dir, group, cfgs[0].train_freq,
                                 make_train_envs, make_eval_env)


def _train_round(q_net: nn.Module, target_net: nn.Module, optimizer: torch.optim.Optimizer,
                 sampler: UniformSampler | PrioritizedSampler | StackedSampler, cfg: Config,
                 n_updates: int, updates: int) -> dict[str, torch.Tensor]:
    """`n_updates` gradient steps; the target net is refreshed every C of them."""
    uniform = not isinstance(sampler, PrioritizedSampler)
    if uniform:  # D does not change during a round: draw all minibatches at once (fewer ops)
        big = sampler.sample(n_updates * cfg.batch_size, cfg.gamma, cfg.n_step)
        rows = big.discount.dim() - 1  # the sample's rows: (N,), or (K, N) for K stacked seeds
        chunks = list(zip(*(t.split(cfg.batch_size, dim=rows)
                            for t in (*big.batch, big.discount, big.idx)), strict=True))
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
                hard_update(target_net, q_net)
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
    lo, n = start * cfg.batch_size, (end - start) * cfg.batch_size
    b, rows = big.batch, big.discount.dim() - 1  # rows: dim 1 with a leading seed dimension

    def part(t: torch.Tensor) -> torch.Tensor:
        return t.narrow(rows, lo, n)

    with torch.no_grad():
        next_q_target = target_net(part(b.next_obs))  # (..., segment B, A)
        if cfg.double:
            return list(next_q_target.split(cfg.batch_size, dim=rows))
        y = td_target(part(b.rew), part(b.terminated), part(big.discount), next_q_target)
    return list(y.split(cfg.batch_size, dim=rows))


def _optimizer(cfg: Config, q_net: nn.Module) -> torch.optim.Optimizer:
    if cfg.optimizer == "rmsprop":  # Nature 2015: squared-gradient momentum 0.95, min sq. 0.01
        return torch.optim.RMSprop(q_net.parameters(), lr=cfg.lr, alpha=0.95, eps=0.01,
                                   centered=True, foreach=True)
    try:
        return torch.optim.Adam(q_net.parameters(), lr=cfg.lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(q_net.parameters(), lr=cfg.lr, foreach=True)


def _policy(q_net: nn.Module, spaces: Spaces, epsilon: float, device: torch.device
            ) -> TrainedPolicy:
    """Greedy in Q_φ; deterministic=False: ε-greedy with the schedule's final ε."""
    return TrainedPolicy(spaces, lambda obs: q_net(obs).argmax(dim=1),
                         epsilon_greedy(q_net, epsilon), device=device)


def load_policy(payload: dict[str, Any], device: str = "cpu") -> Policy:
    """Greedy policy a = argmax_a Q_φ(s, a) from a checkpoint."""
    cfg = from_dict(Config, payload["config"], source="checkpoint config")
    state = payload["state"].get("agent", payload["state"])  # step_*.pt or best.pt
    spaces = Spaces.from_state(state["spaces"])
    q_net = build_q_network(cfg, spaces.obs_shape, spaces.act_dim, spaces.obs_keys)
    q_net.load_state_dict(state["q_net"])
    q_net.eval()
    return _policy(q_net.to(device), spaces, cfg.eps_end, torch.device(device))
