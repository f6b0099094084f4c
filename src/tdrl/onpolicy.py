"""Plumbing shared by the on-policy algorithms (VPG, PPO): policies, rollouts, return estimators.

What lives here is what both algorithms need identically: the policy modules (categorical for
Discrete actions, diagonal Gaussian for Box), running observation/return normalisers, the
rollout collector on SAME_STEP vector envs, and the per-timestep estimators Ψ_t of the lecture
(R(τ), reward-to-go, GAE advantages). The losses built from them stay in `algos/vpg.py` and
`algos/ppo.py`.

Shapes: rollouts are time-major, (T, N, ...) with T steps of N sub-envs. `episode_end[t, i]` is 1
when sub-env i's episode ended at step t (terminated or truncated); with SAME_STEP autoreset the
observation stored at t + 1 then already belongs to the next episode.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from tdrl.config import RunSettings, check_run_settings
from tdrl.envs.vector import finished_episodes, real_next_obs
from tdrl.errors import ConfigError, UserError
from tdrl.nets import mlp
from tdrl.optim import fused_adam_step

ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}
LOG_2PI = math.log(2.0 * math.pi)
Tensor = torch.Tensor
Pair = tuple[torch.Tensor, torch.Tensor]


# ---- policies ----------------------------------------------------------------------------



class OnPolicySettings(RunSettings, Protocol):
    """Config fields `check_onpolicy_settings` reads (vpg's and ppo's Configs declare them)."""

    gamma: float
    gae_lambda: float


def check_onpolicy_settings(cfg: OnPolicySettings) -> None:
    """The checks VPG and PPO share; messages name the flag that fixes them."""
    check_run_settings(cfg)
    if cfg.device.startswith("cuda"):
        raise ConfigError("vpg/ppo run on the CPU (per-step inference on small MLPs); "
                          "use --device cpu")
    if not 0.0 <= cfg.gamma <= 1.0 or not 0.0 <= cfg.gae_lambda <= 1.0:
        raise ConfigError("gamma and gae_lambda must be in [0, 1]; e.g. --gamma 0.99")


def inference_forward(net: nn.Module) -> Callable[[Tensor], Tensor]:
    """The function `net` computes, as plain addmm / activation calls on its live parameters.

    For the per-env-step forward under no_grad: at batch 1 the nn.Module call machinery (six
    `_call_impl`s for a 2-hidden-layer MLP) costs more than the matrix products. Anything but
    an `mlp()`-style stack of Linear and ReLU/Tanh layers falls back to `net` itself.
    """
    activations: dict[type[nn.Module], Callable[[Tensor], Tensor]] = {
        nn.ReLU: torch.relu_, nn.Tanh: torch.tanh_}
    layers: list[list[Any]] = []  # [Wᵀ (view, tracks optimiser steps), b, activation | None]
    for m in net if isinstance(net, nn.Sequential) else [net]:
        if isinstance(m, nn.Linear) and m.bias is not None:
            layers.append([m.weight.t(), m.bias, None])
        elif type(m) in activations and layers and layers[-1][2] is None:
            layers[-1][2] = activations[type(m)]
        else:
            return net

    def forward(x: Tensor) -> Tensor:
        for w_t, b, act in layers:
            x = torch.addmm(b, x, w_t)
            if act is not None:
                x = act(x)
        return x

    return forward


def diag_gaussian_log_prob(act: Tensor, mu: Tensor, log_std: Tensor) -> Tensor:
    """log π(a|s) = −½ (Σ_i ((a_i − μ_i)² / σ_i² + 2 log σ_i) + k log 2π) (lecture); (B,)."""
    k = act.shape[-1]
    z = (act - mu) * torch.exp(-log_std)  # (a − μ) / σ, (B, k)
    # Σ_i 2 log σ_i does not depend on the sample: summed once over k, not per row
    return -0.5 * (z.square().sum(-1) + k * LOG_2PI) - log_std.sum()


class StochasticPolicy(Protocol):
    """What the on-policy algorithms ask of a policy π_θ(a|s)."""

    def sample(self, obs: Tensor, generator: torch.Generator) -> Pair:
        """(a ~ π(·|s), log π(a|s)) for a batch of observations."""
        ...

    def log_prob_entropy(self, obs: Tensor, act: Tensor) -> Pair:
        """(log π(a|s), H[π(·|s)]), both (B,)."""
        ...

    def sampler(self) -> Callable[[Tensor, torch.Generator], Tensor]:
        """a ~ π(·|s) only, for one collection pass (the collector gets log π for the whole
        rollout at once afterwards); draws the same random numbers as `sample`."""
        ...

    def mode(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action used for evaluation (argmax / mean)."""
        ...


class CategoricalPolicy(nn.Module):
    """π_θ(a|s) = softmax(logits_θ(s))_a for Discrete action spaces."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: tuple[int, ...],
                 activation: str = "tanh"):
        super().__init__()
        self.logits_net = mlp([obs_dim, *hidden, n_actions], ACTIVATIONS[activation])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.log_softmax(self.logits_net(obs), dim=-1)  # (B, A) normalised log-probs

    def sample(self, obs: Tensor, generator: torch.Generator) -> Pair:
        logp_all = self(obs)
        # inverse-CDF sampling: a = #{k : F(k) < u}; a few vector ops, ~10x cheaper than
        # torch.multinomial on small batches
        u = torch.rand((obs.shape[0], 1), generator=generator)
        cdf = logp_all.exp().cumsum(-1)  # (B, A)
        act = (cdf < u).sum(-1, keepdim=True).clamp_(max=logp_all.shape[-1] - 1)  # (B, 1)
        return act.squeeze(-1), logp_all.gather(-1, act).squeeze(-1)

    def sampler(self) -> Callable[[Tensor, torch.Generator], Tensor]:
        logits_fn = inference_forward(self.logits_net)

        def draw(obs: Tensor, generator: torch.Generator) -> Tensor:
            u = torch.rand((obs.shape[0], 1), generator=generator)  # as in `sample`
            cdf = torch.softmax(logits_fn(obs), -1).cumsum_(-1)  # (B, A)
            return (cdf < u).sum(-1).clamp_(max=cdf.shape[-1] - 1)  # (B,)

        return draw

    def log_prob_entropy(self, obs: Tensor, act: Tensor) -> Pair:
        logp_all = self(obs)
        logp = logp_all.gather(-1, act.long().unsqueeze(-1)).squeeze(-1)
        entropy = -(logp_all.exp() * logp_all).sum(-1)
        return logp, entropy

    def mode(self, obs: torch.Tensor) -> torch.Tensor:
        return self.logits_net(obs).argmax(-1)


class GaussianPolicy(nn.Module):
    """π_θ(a|s) = N(μ_θ(s), diag σ²) with a state-independent, learned log σ (Box actions)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...],
                 activation: str = "tanh", log_std_init: float = 0.0):
        super().__init__()
        self.mu_net = mlp([obs_dim, *hidden, act_dim], ACTIVATIONS[activation])
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mu_net(obs)

    def sample(self, obs: Tensor, generator: torch.Generator) -> Pair:
        mu = self.mu_net(obs)
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype)
        act = mu + self.log_std.exp() * eps  # unclipped: the env sees a clipped copy
        return act, diag_gaussian_log_prob(act, mu, self.log_std)

    def sampler(self) -> Callable[[Tensor, torch.Generator], Tensor]:
        mu_fn, std = inference_forward(self.mu_net), self.log_std.exp()  # σ: fixed for the pass

        def draw(obs: Tensor, generator: torch.Generator) -> Tensor:
            mu = mu_fn(obs)
            eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype)  # as in `sample`
            return eps.mul_(std).add_(mu)  # μ + σ ε

        return draw

    def log_prob_entropy(self, obs: Tensor, act: Tensor) -> Pair:
        mu = self.mu_net(obs)
        # H = Σ_i (log σ_i + ½ log 2πe), the same for every state
        entropy = (self.log_std + 0.5 * (LOG_2PI + 1.0)).sum().expand(mu.shape[0])
        return diag_gaussian_log_prob(act, mu, self.log_std), entropy

    def mode(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mu_net(obs)


def clip_grad_norm(params: list[nn.Parameter], max_norm: float) -> Tensor:
    """Scale all gradients by min(1, max_norm / ‖g‖) in two fused ops; returns ‖g‖ (no sync)."""
    grads = [p.grad for p in params if p.grad is not None]
    norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
    torch._foreach_mul_(grads, torch.clamp(max_norm / (norm + 1e-6), max=1.0))
    return norm


class FlatParameters:
    """The parameters of some modules as views into one buffer, their gradients into another.

    Same parameters, same optimiser maths, fewer kernels: with ~14 small tensors per update the
    per-tensor loops of Adam, gradient clipping and zero_grad cost more than the arithmetic, so
    the optimiser is given the one flat tensor `param` instead. The modules keep their own
    nn.Parameters (state dicts unchanged); their `.data` and `.grad` are views into the buffers
    (backward accumulates into an existing .grad in place), so `zero_grad` here must be used,
    never one that sets the module gradients to None.
    """

    def __init__(self, modules: list[nn.Module]):
        self.params = params = [p for m in modules for p in m.parameters()]
        n = sum(p.numel() for p in params)
        self.param = nn.Parameter(torch.empty(n))  # the optimiser's view of all of them
        self.param.grad = torch.zeros(n)
        offset = 0
        with torch.no_grad():
            for p in params:
                k = p.numel()
                self.param[offset:offset + k].copy_(p.flatten())
                p.data = self.param.data[offset:offset + k].view_as(p)
                p.grad = self.param.grad[offset:offset + k].view_as(p)
                offset += k

    def optimizer_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """An optimiser state dict over the separate tensors (checkpoints written before the flat
        buffer) as one over `param`: each per-tensor buffer concatenated in parameter order."""
        groups = state["param_groups"]
        if len(groups) != 1 or len(groups[0]["params"]) == 1:
            return state  # already flat (or not ours to convert: load_state_dict will say so)
        per_tensor = state["state"]
        first = next(iter(per_tensor.values()), None)
        if first is None:
            return {"state": {}, "param_groups": [{**groups[0], "params": [0]}]}
        flat: dict[str, Any] = {"step": first["step"]}
        for key in ("exp_avg", "exp_avg_sq"):
            flat[key] = torch.cat([per_tensor[i][key].flatten() if i in per_tensor
                                   else torch.zeros(p.numel())
                                   for i, p in zip(groups[0]["params"], self.params, strict=True)])
        return {"state": {0: flat}, "param_groups": [{**groups[0], "params": [0]}]}

    def zero_grad(self) -> None:
        assert self.param.grad is not None
        self.param.grad.zero_()

    def clip_grad_norm(self, max_norm: float) -> Tensor:
        """g ← g · min(1, max_norm / ‖g‖) over all parameters at once; returns ‖g‖ (no sync)."""
        grad = self.param.grad
        assert grad is not None
        norm = torch.linalg.vector_norm(grad)
        grad.mul_(torch.clamp(max_norm / (norm + 1e-6), max=1.0))
        return norm


def adam_step(opt: torch.optim.Optimizer) -> None:
    """`opt.step()` on the gradients in `.grad`, through `tdrl.optim.fused_adam_step` where it
    applies: torch.optim's step wrapper costs ~90 µs a call here, almost as much as the fused
    kernel's update of all 140k parameters of two 256×256 MLPs, and PPO makes 160 such steps
    per HalfCheetah rollout."""
    grads = [p.grad for p in opt.param_groups[0]["params"]]
    if any(g is None for g in grads) or not fused_adam_step(opt, grads):  # type: ignore[arg-type]
        opt.step()


def orthogonal_init(module: nn.Module, head_gain: float) -> None:
    """Orthogonal weights (gain √2, last layer `head_gain`), zero biases (Engstrom et al. 2020)."""
    linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
    for i, layer in enumerate(linears):
        nn.init.orthogonal_(layer.weight, gain=head_gain if i == len(linears) - 1 else math.sqrt(2))
        nn.init.zeros_(layer.bias)


class SpaceInfo(NamedTuple):
    """What a checkpoint must remember about the env to rebuild the policy without it."""

    obs_dim: int
    discrete: bool
    act_dim: int  # number of actions (Discrete) or action dimensions (Box)
    low: list[float]
    high: list[float]


def space_info(obs_space: gym.Space, act_space: gym.Space, env_id: str) -> SpaceInfo:
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise UserError(f"on-policy algorithms here need flat Box observations; '{env_id}' has "
                        f"{obs_space}: flatten it with a wrapper or use dqn for images")
    if isinstance(act_space, gym.spaces.Discrete):
        return SpaceInfo(int(obs_space.shape[0]), True, int(act_space.n), [], [])
    if isinstance(act_space, gym.spaces.Box) and len(act_space.shape) == 1:
        return SpaceInfo(int(obs_space.shape[0]), False, int(act_space.shape[0]),
                         [float(x) for x in act_space.low], [float(x) for x in act_space.high])
    raise UserError(f"'{env_id}' has action space {act_space}; vpg/ppo support Discrete and flat "
                    f"Box actions: use dqn or sac for others")


def make_policy(info: SpaceInfo, hidden: tuple[int, ...], activation: str,
                log_std_init: float = 0.0, ortho_init: bool = True) -> nn.Module:
    policy: nn.Module
    if info.discrete:
        policy = CategoricalPolicy(info.obs_dim, info.act_dim, hidden, activation)
    else:
        policy = GaussianPolicy(info.obs_dim, info.act_dim, hidden, activation, log_std_init)
    if ortho_init:
        orthogonal_init(policy, head_gain=0.01)  # near-uniform / near-μ=0 start
    return policy


def make_value(obs_dim: int, hidden: tuple[int, ...], activation: str,
               ortho_init: bool = True) -> nn.Module:
    """V_φ(s): an MLP with a scalar head."""
    value = mlp([obs_dim, *hidden, 1], ACTIVATIONS[activation])
    if ortho_init:
        orthogonal_init(value, head_gain=1.0)
    return value


# ---- normalisation -----------------------------------------------------------------------


class RunningMeanStd:
    """Mean and variance of a stream, merged batch by batch (Chan et al.'s parallel formula)."""

    def __init__(self, shape: tuple[int, ...] = ()):
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = 1e-4  # a tiny prior count keeps the first merge well defined

    def update(self, x: np.ndarray) -> None:
        n = x.shape[0]  # hand-written mean/var: np.var's Python overhead dominates at n = 1
        if n == 1:  # one env: the batch variance is 0 and its mean the row; same floats, 5 ops
            delta, total = x[0] - self.mean, self.count + 1
            self.var = (self.var * self.count + delta**2 * self.count / total) / total
            self.mean, self.count = self.mean + delta / total, total
            return
        batch_mean = x.sum(0) / n
        batch_var = np.square(x - batch_mean).sum(0) / n
        delta, total = batch_mean - self.mean, self.count + n
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        self.mean = self.mean + delta * n / total
        self.var, self.count = m2 / total, total

    def state_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": float(self.count)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.mean = np.asarray(state["mean"], np.float64)  # tensors after a checkpoint load
        self.var = np.asarray(state["var"], np.float64)
        self.count = float(state["count"])


def normalize_obs(obs: np.ndarray, rms: RunningMeanStd | None, clip: float = 10.0) -> np.ndarray:
    if rms is None:
        return obs.astype(np.float32, copy=False)
    z = (obs - rms.mean) / np.sqrt(rms.var + 1e-8)
    # np.clip's Python dispatch costs more than the two ufuncs it calls, at one row per step
    return np.minimum(np.maximum(z, -clip, out=z), clip, out=z).astype(np.float32)


# ---- return estimators Ψ_t ---------------------------------------------------------------


def reward_to_go(rew: torch.Tensor, episode_end: torch.Tensor, gamma: float = 1.0) -> torch.Tensor:
    """R̂_t = Σ_{t' ≥ t, same episode} γ^{t'−t} r_{t'}; (T, N) -> (T, N).

    The sum stops at the episode's end; a tail still running at the rollout's end sums only
    the rewards seen so far (callers either mask such tails out or bootstrap them).
    """
    return backward_recursion(rew, gamma * (1.0 - episode_end))


def backward_recursion(x: Tensor, decay: Tensor) -> Tensor:
    """y_t = x_t + decay_t · y_{t+1}, y_T = 0, backwards over the time axis; (T, N) -> (T, N).

    A loop over T in numpy on views of the tensors: the recursion is sequential in t, and
    per step a numpy op on N numbers costs a fraction of a torch op (6.6 -> 0.5 ms at T = 512).
    The same float32 operations in the same order as the torch loop, so the same numbers.
    """
    x_np, decay_np = x.numpy(), decay.numpy()
    out = np.empty_like(x_np)
    running = np.zeros_like(x_np[0])
    for t in range(x_np.shape[0] - 1, -1, -1):
        running = x_np[t] + decay_np[t] * running
        out[t] = running
    return torch.from_numpy(out)


def episode_return(rew: Tensor, episode_end: Tensor, gamma: float = 1.0) -> Tensor:
    """R(τ) = Σ_t γ^t r_t of the episode each step belongs to, broadcast to all its steps."""
    rtg = reward_to_go(rew, episode_end, gamma)
    out = torch.empty_like(rew)
    out[0] = rtg[0]  # a rollout starts an episode (the complete-episode collector resets)
    for t in range(1, rew.shape[0]):
        starts = episode_end[t - 1]  # the previous step ended an episode: a new one starts here
        out[t] = starts * rtg[t] + (1.0 - starts) * out[t - 1]
    return out


def next_state_values(values: torch.Tensor, last_values: torch.Tensor, terminated: torch.Tensor,
                      truncated: torch.Tensor, final_values: torch.Tensor) -> torch.Tensor:
    """V(s_{t+1}) for every step, as a target should see it; (T, N).

    0 after a termination; V(true final obs) after a truncation (info["final_obs"], since the
    stored next observation is already the reset one); V(s_T) of the observation after the
    rollout at its last step; otherwise the value stored for the next step.
    """
    nxt = torch.cat([values[1:], last_values.unsqueeze(0)], 0)
    nxt = torch.where(truncated.bool(), final_values, nxt)  # truncation still bootstraps
    return nxt * (1.0 - terminated)  # termination does not


def gae(rew: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor,
        episode_end: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """GAE(γ, λ) advantages Â_t = Σ_l (γλ)^l δ_{t+l}, δ_t = r_t + γ V(s_{t+1}) − V(s_t).

    The sum stops at an episode's end (its δ already holds the right bootstrap, see
    `next_state_values`). λ = 1 gives Monte-Carlo returns minus V; λ = 0 the one-step TD error.
    """
    delta = rew + gamma * next_values - values  # (T, N)
    return backward_recursion(delta, gamma * lam * (1.0 - episode_end))  # Â_t = δ_t + γλ Â_{t+1}


def normalize(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    return (x - x.mean()) / (x.std() + eps)


# ---- rollouts ----------------------------------------------------------------------------


class Rollout(NamedTuple):
    """One batch of on-policy experience, time-major."""

    obs: torch.Tensor  # (T, N, obs_dim), normalised as the policy saw it
    act: torch.Tensor  # (T, N) int64 or (T, N, act_dim) unclipped samples
    logp: torch.Tensor  # (T, N) log π_θold(a|s) at collection time
    values: torch.Tensor  # (T, N) V(s_t) at collection time (0 without a critic)
    rew: torch.Tensor  # (T, N) reward (scaled when return normalisation is on)
    terminated: torch.Tensor  # (T, N) 1.0: s_{t+1} is terminal
    truncated: torch.Tensor  # (T, N) 1.0: time limit hit at t (and not terminated)
    final_values: torch.Tensor  # (T, N) V(true final obs) where truncated, else 0
    last_values: torch.Tensor  # (N,) V(s_T) of the observation after the rollout
    mask: torch.Tensor  # (T, N) 1.0 for steps that belong to the batch

    @property
    def episode_end(self) -> torch.Tensor:
        return torch.maximum(self.terminated, self.truncated)


class Collector:
    """Steps N SAME_STEP sub-envs with the current policy and records `Rollout`s.

    Two modes, chosen per call:
    - fixed length (`complete_episodes=False`): exactly T steps per sub-env; episodes cut by
      the rollout's end continue in the next rollout and are bootstrapped with V(s_T).
    - complete episodes (`complete_episodes=True`): every sub-env is reset (seeded) at the
      start, runs at least T steps and then until its current episode ends; steps after that
      (the start of an episode we will not finish) are masked out. No episode is cut, so
      R(τ) and reward-to-go need no value function — at the price of the masked steps.
    """

    def __init__(self, envs: gym.vector.VectorEnv, info: SpaceInfo, seed: int,
                 normalize_observations: bool, normalize_returns: bool, gamma: float):
        self.envs, self.info, self.seed, self.gamma = envs, info, seed, gamma
        self.num_envs = envs.num_envs
        self.obs_rms = RunningMeanStd((info.obs_dim,)) if normalize_observations else None
        self.ret_rms = RunningMeanStd(()) if normalize_returns else None
        self.discounted = np.zeros(self.num_envs)  # running Σ γ^k r per sub-env, for ret_rms
        self.low = np.asarray(info.low, np.float32)
        self.high = np.asarray(info.high, np.float32)
        self.raw_obs: np.ndarray | None = None
        self.episodes: list[tuple[float, int]] = []  # finished (return, length) since last read

    def reset(self, reset_index: int) -> None:
        # one seed per reset index makes a complete-episode run replay exactly after resume
        seed = int(np.random.SeedSequence([self.seed, 0, reset_index]).generate_state(1)[0])
        self.raw_obs, _ = self.envs.reset(seed=seed)
        self.discounted[:] = 0.0

    def observe(self, raw: np.ndarray, update: bool) -> torch.Tensor:
        if update and self.obs_rms is not None:
            self.obs_rms.update(raw)
        return torch.from_numpy(normalize_obs(raw, self.obs_rms))

    def env_action(self, act: torch.Tensor) -> np.ndarray:
        a = act.numpy()
        return a if self.info.discrete else np.minimum(np.maximum(a, self.low), self.high)

    def scale_rewards(self, rew: np.ndarray, ended: np.ndarray) -> np.ndarray:
        """r / std(discounted return) when return normalisation is on (reward scaling)."""
        if self.ret_rms is None:
            return rew
        self.discounted = self.discounted * self.gamma + rew
        self.ret_rms.update(self.discounted)
        self.discounted[ended] = 0.0
        return rew / np.sqrt(self.ret_rms.var + 1e-8)

    @torch.no_grad()
    def collect(self, policy: Any, value: nn.Module | None, steps: int, generator: torch.Generator,
                complete_episodes: bool, max_factor: int = 4) -> Rollout:
        """`steps` per sub-env (fixed) or ≥ `steps` until each sub-env's episode ends (complete).

        Only the action needs the networks inside the env loop; log π_θold(a|s), V(s_t), V(s_T)
        and V(true final obs) use the same parameters (nothing is updated during collection),
        so they are computed afterwards in one batched forward each: the same numbers at a
        fraction of the per-call overhead of T·N single-observation forwards.
        """
        assert self.raw_obs is not None, "call reset() first"
        n = self.num_envs
        draw = policy.sampler()
        active = np.ones(n, dtype=bool)
        obs_seq: list[Tensor] = []
        act_seq: list[Tensor] = []
        arrays: dict[str, list[np.ndarray]] = {"rew": [], "terminated": [], "truncated": [],
                                               "mask": []}
        final_obs: list[tuple[int, np.ndarray, np.ndarray]] = []  # (t, sub-envs, normalised obs)
        obs = self.observe(self.raw_obs, update=True)
        t = 0
        while True:
            act = draw(obs, generator)
            raw_next, rew, term, trunc, infos = self.envs.step(self.env_action(act))
            trunc = trunc & ~term
            ended = term | trunc
            if value is not None and trunc.any():
                idx = np.flatnonzero(trunc)
                # normalised now: the statistics must be those the step's own obs saw
                final_obs.append((t, idx, normalize_obs(real_next_obs(raw_next, infos)[idx],
                                                        self.obs_rms)))
            if "_episode" in infos:  # only episodes that belong to the batch are reported
                self.episodes += [ep for ep, i in zip(finished_episodes(infos), np.flatnonzero(
                    infos["_episode"]), strict=True) if active[i]]
            obs_seq.append(obs)
            act_seq.append(act)
            for key, array in (("rew", self.scale_rewards(np.asarray(rew, np.float64), ended)),
                               ("terminated", term), ("truncated", trunc),
                               ("mask", active.copy())):
                arrays[key].append(array)
            t += 1
            self.raw_obs = raw_next
            obs = self.observe(raw_next, update=True)
            if not complete_episodes:
                if t >= steps:
                    break
                continue
            active &= ~(ended & (t >= steps))  # this sub-env's last kept episode just ended
            if not active.any():
                break
            if t >= max_factor * steps:  # an episode that never ends cannot be used whole
                break
        stacked = {k: torch.from_numpy(np.stack(v).astype(np.float32)) for k, v in arrays.items()}
        stacked["obs"], stacked["act"] = torch.stack(obs_seq), torch.stack(act_seq)
        flat_obs, flat_act = stacked["obs"].flatten(0, 1), stacked["act"].flatten(0, 1)
        stacked["logp"] = policy.log_prob_entropy(flat_obs, flat_act)[0].view(t, n)
        stacked["values"], last_v, stacked["final_values"] = self._values(
            value, flat_obs, obs, final_obs, t)
        if complete_episodes:
            stacked["mask"] = stacked["mask"] * _complete_mask(stacked)
        return Rollout(last_values=last_v, **stacked)

    def _values(self, value: nn.Module | None, flat_obs: Tensor, last_obs: Tensor,
                final_obs: list[tuple[int, np.ndarray, np.ndarray]], t: int) -> tuple[Tensor, ...]:
        """V(s_t) (T, N), V(s_T) (N,) and V(true final obs) where truncated (T, N), in one forward."""
        n = self.num_envs
        final_v = torch.zeros(t, n)
        if value is None:
            return torch.zeros(t, n), torch.zeros(n), final_v
        parts = [flat_obs, last_obs] + [torch.from_numpy(o) for _, _, o in final_obs]
        v = value(torch.cat(parts)).squeeze(-1)
        for (step, idx, _), v_final in zip(final_obs, v[(t + 1) * n:].split(
                [len(idx) for _, idx, _ in final_obs]), strict=True):
            final_v[step, torch.from_numpy(idx)] = v_final
        return v[:t * n].view(t, n), v[t * n:(t + 1) * n], final_v

    def pop_episodes(self) -> list[tuple[float, int]]:
        out, self.episodes = self.episodes, []
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"obs_rms": self.obs_rms.state_dict() if self.obs_rms else None,
                "ret_rms": self.ret_rms.state_dict() if self.ret_rms else None}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if self.obs_rms is not None and state.get("obs_rms"):
            self.obs_rms.load_state_dict(state["obs_rms"])
        if self.ret_rms is not None and state.get("ret_rms"):
            self.ret_rms.load_state_dict(state["ret_rms"])


def _complete_mask(cols: dict[str, torch.Tensor]) -> torch.Tensor:
    """1 up to each sub-env's last episode end, 0 after it (an unfinished tail is never used)."""
    ended = torch.maximum(cols["terminated"], cols["truncated"])  # (T, N)
    # steps at or before the last end: the number of ends from t onwards is > 0
    ends_from_t = torch.flip(torch.cumsum(torch.flip(ended, [0]), 0), [0])
    return (ends_from_t > 0).float()


def deterministic_policy(policy: nn.Module, info: SpaceInfo,
                         obs_rms: RunningMeanStd | None) -> Callable[[Any], Any]:
    """One observation -> the mode action (argmax / clipped mean), with frozen normalisation."""
    low, high = np.asarray(info.low, np.float32), np.asarray(info.high, np.float32)

    @torch.no_grad()
    def act(obs: Any) -> Any:
        x = torch.from_numpy(normalize_obs(np.asarray(obs, np.float64)[None], obs_rms))
        a = policy.mode(x)[0].numpy()
        return int(a) if info.discrete else np.clip(a, low, high)

    return act


def rms_from_state(state: dict[str, Any] | None) -> RunningMeanStd | None:
    if not state:
        return None
    rms = RunningMeanStd()
    rms.load_state_dict({k: (v.numpy() if isinstance(v, torch.Tensor) else v)
                         for k, v in state.items()})
    return rms


def evaluate_and_log(cfg: Any, run: Any, step: int, policy: nn.Module, info: SpaceInfo,
                     collector: Collector) -> dict[str, float]:
    """Whole-episode evaluation of the deterministic policy (with the run's obs normaliser),
    logged as eval/return_mean and eval/return_std at `step`."""
    from tdrl.envs import make_env
    from tdrl.evaluation import evaluate_policy

    if not cfg.eval_episodes:
        return {}
    env = make_env(cfg.env, **cfg.env_kwargs)
    result = evaluate_policy(env, deterministic_policy(policy, info, collector.obs_rms),
                             cfg.eval_episodes, seed=cfg.seed)
    run.log(step, {"eval/return_mean": result["return_mean"],
                   "eval/return_std": result["return_std"]})
    return {"eval_return_mean": result["return_mean"], "eval_return_std": result["return_std"]}
