"""Plumbing shared by DDPG, TD3 and SAC; their math (targets, losses, update order) stays in
`tdrl.algos.{ddpg,td3,sac}`.

What lives here is what the three Algorithm 1s have in common and what is not the lecture's
subject: lines 3–8 and 17–18 (collect with the current policy, store (s, a, r, s', d) in D,
reset at episode ends, decide when it is "time to update"), action rescaling, the networks the
three share (a tanh-bounded deterministic actor, a batched ensemble of Q-functions), evaluation
and checkpoints.

Actions. Every actor works in the normalised box [-1, 1]^|A|; `ActionBounds.to_env` maps it
affinely onto the env's [a_Low, a_High]. The replay buffer stores normalised actions, so
"clip(·, a_Low, a_High)" in the lecture is `clamp(·, -1, 1)` here and noise scales are in units
of half the action range (TD3's `σ · max_action`).

Resume. With `num_envs == 1` every episode's reset is seeded from (seed, episode), and periodic
checkpoints are written only at episode ends, holding networks, optimisers, the replay buffer
and every RNG state: a resumed CPU run then repeats the uninterrupted one exactly. With several
envs a checkpoint is taken mid-episode and the resumed run continues from fresh resets.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from tdrl.buffers import Batch, ReplayBuffer
from tdrl.config import RunSettings, check_run_settings
from tdrl.envs import make_env
from tdrl.envs.vector import finished_episodes, make_vec_env, real_next_obs
from tdrl.errors import ConfigError, UserError
from tdrl.evaluation import Policy, episode_seed, evaluate_policy
from tdrl.nets import batched_linear, mlp
from tdrl.run import Run
from tdrl.utils import (
    PRECISIONS,
    flush_denormals,
    matmul_precision,
    resolve_device,
    resolve_precision,
    rng_state,
    seed_everything,
    set_rng_state,
)


class OffPolicySettings(RunSettings, Protocol):
    """Config fields the shared loop reads (each algorithm's Config declares them)."""

    buffer_size: int
    batch_size: int
    learning_starts: int
    update_every: int
    utd_ratio: float
    gamma: float
    rho: float
    actor_lr: float
    critic_lr: float
    actor_hidden: tuple[int, ...]
    critic_hidden: tuple[int, ...]
    eval_every: int
    compile: bool
    precision: str


def check_offpolicy_settings(cfg: OffPolicySettings) -> None:
    """Validate the shared off-policy fields once; messages name the flag that fixes them."""
    check_run_settings(cfg)
    if not 0.0 <= cfg.gamma <= 1.0:
        raise ConfigError(f"gamma must be in [0, 1], got {cfg.gamma}; pass --gamma 0.99")
    if not 0.0 <= cfg.rho < 1.0:
        raise ConfigError(f"rho must be in [0, 1) (φ_targ ← ρ φ_targ + (1−ρ) φ), got {cfg.rho}; "
                          f"pass --rho 0.995")
    for name in ("batch_size", "buffer_size", "update_every"):
        if getattr(cfg, name) < 1:
            raise ConfigError(f"{name} must be >= 1, got {getattr(cfg, name)}")
    if cfg.buffer_size < cfg.batch_size:
        raise ConfigError(f"buffer_size ({cfg.buffer_size}) must be >= batch_size "
                          f"({cfg.batch_size}); raise --buffer-size")
    if cfg.learning_starts < 0:
        raise ConfigError(f"learning_starts must be >= 0, got {cfg.learning_starts}")
    if not cfg.utd_ratio > 0:
        raise ConfigError(f"utd_ratio must be > 0 (gradient steps per env step), got "
                          f"{cfg.utd_ratio}; pass --utd-ratio 1")
    for name in ("actor_lr", "critic_lr"):
        if not getattr(cfg, name) > 0:
            raise ConfigError(f"{name} must be > 0, got {getattr(cfg, name)}")
    for name in ("actor_hidden", "critic_hidden"):
        sizes = getattr(cfg, name)
        if not sizes or min(sizes) < 1:
            raise ConfigError(f"{name} must list positive layer widths, got {sizes}; "
                              f"pass --{name.replace('_', '-')} 256,256")
    if cfg.eval_every < 0:
        raise ConfigError(f"eval_every must be >= 0 (0: only at the end), got {cfg.eval_every}")
    if cfg.precision not in PRECISIONS:
        raise ConfigError(f"precision must be one of {', '.join(PRECISIONS)}, got "
                          f"'{cfg.precision}'; pass --precision auto")


# ---- spaces and action rescaling --------------------------------------------------------


@dataclass(frozen=True)
class Spaces:
    """What the networks need to know about the env: flat obs size and the action box."""

    obs_dim: int
    act_low: tuple[float, ...]
    act_high: tuple[float, ...]

    @property
    def act_dim(self) -> int:
        return len(self.act_low)

    def to_env(self, act: np.ndarray) -> np.ndarray:
        """Normalised a ∈ [-1, 1] → env action a_Low + (a + 1)/2 (a_High − a_Low)."""
        low, high = np.asarray(self.act_low), np.asarray(self.act_high)
        return (low + 0.5 * (act + 1.0) * (high - low)).astype(np.float32)

    def as_state(self) -> dict[str, Any]:
        return {"obs_dim": self.obs_dim, "act_low": list(self.act_low),
                "act_high": list(self.act_high)}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Spaces:
        return cls(int(state["obs_dim"]), tuple(map(float, state["act_low"])),
                   tuple(map(float, state["act_high"])))


def check_spaces(obs_space: gym.Space, act_space: gym.Space, algo: str, env_id: str) -> Spaces:
    """Box observations and a bounded Box action space, or a UserError naming the way out."""
    if not isinstance(act_space, gym.spaces.Box):
        raise UserError(f"{algo} needs a continuous (Box) action space; '{env_id}' has "
                        f"{act_space}: use dqn instead")
    if not (np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))):
        raise UserError(f"{algo} squashes actions into the env's bounds, but '{env_id}' has "
                        f"unbounded actions {act_space}; wrap it with "
                        f"gymnasium.wrappers.ClipAction or give it finite bounds")
    if not isinstance(obs_space, gym.spaces.Box):
        raise UserError(f"{algo} needs Box (vector) observations; '{env_id}' has {obs_space}: "
                        f"flatten them with gymnasium.wrappers.FlattenObservation")
    return Spaces(int(np.prod(obs_space.shape)), tuple(map(float, act_space.low.ravel())),
                  tuple(map(float, act_space.high.ravel())))


# ---- networks the three share -----------------------------------------------------------


def relu_inplace() -> nn.Module:
    """ReLU that overwrites the preceding Linear's output (its backward does not need it)."""
    return nn.ReLU(inplace=True)


def deterministic_actor(obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> nn.Sequential:
    """μ_θ(s) ∈ [-1, 1]^|A| (tanh output, rescaled to the env's bounds outside)."""
    return mlp([obs_dim, *hidden, act_dim], relu_inplace, nn.Tanh)  # type: ignore[arg-type]


class QEnsemble(nn.Module):
    """n independent Q-networks Q_φ1..Q_φn as one module with stacked weights.

    Layer k holds W_k: (n, fan_in, fan_out), so one batched product evaluates every member on the same
    (s, a) batch: TD3's and SAC's twin critics cost one call per layer instead of two networks'
    worth of Python and kernel launches, and one optimiser over a handful of tensors updates both
    (their losses are summed; the members share no parameters, so each gets its own gradient).
    Members are initialised like independent `nn.Linear`s: U(−1/√fan_in, 1/√fan_in).
    """

    def __init__(self, n: int, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        sizes = [obs_dim + act_dim, *hidden, 1]
        self.n = n
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            bound = 1.0 / math.sqrt(fan_in)
            w = torch.empty(n, fan_in, fan_out).uniform_(-bound, bound)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.empty(n, 1, fan_out).uniform_(-bound, bound)))

    def forward(self, obs: torch.Tensor, act: torch.Tensor,
                member: int | None = None) -> torch.Tensor:
        """Q_φi(s, a) for every member i (or only `member`): (n, B), or (1, B)."""
        x = torch.cat([obs, act], dim=-1)  # (B, |S| + |A|)
        weights, biases = list(self.weights), list(self.biases)
        if member is not None:  # TD3's actor only needs Q_φ1: skip the other members' FLOPs
            weights = [w[member:member + 1] for w in weights]
            biases = [b[member:member + 1] for b in biases]
        h = x.expand(weights[0].shape[0], *x.shape)  # (n, B, d), a view: no copy
        last = len(weights) - 1
        for k, (w, b) in enumerate(zip(weights, biases, strict=True)):
            h = batched_linear(h, w, b)  # (n, B, fan_out) = b + h @ W_k
            if k < last:
                # in place is safe (neither the product's nor the bias add's backward reads its
                # output) and saves an allocation plus a pass over (n, B, width) memory
                h = h.relu_()
        return h.squeeze(-1)  # (n, B)


def frozen_copy(module: nn.Module) -> nn.Module:
    """A target network: same weights (line 2: φ_targ ← φ), never touched by an optimiser."""
    import copy

    return copy.deepcopy(module).requires_grad_(False)


def maybe_compile(fn: Callable, enabled: bool) -> Callable:
    """`torch.compile(fn)` when the config asks for it (first calls pay the compile time)."""
    return torch.compile(fn, dynamic=False) if enabled else fn


def tensor_policy(actor_fn: Callable[[torch.Tensor], torch.Tensor], spaces: Spaces,
                  device: torch.device | str = "cpu") -> Policy:
    """One observation in, one env action out, deterministic (for evaluation and `tdrl eval`)."""

    @torch.inference_mode()
    def policy(obs: Any) -> np.ndarray:
        s = torch.as_tensor(np.asarray(obs, dtype=np.float32).reshape(1, -1), device=device)
        return spaces.to_env(actor_fn(s)[0].cpu().numpy())

    return policy


# ---- the loop of Algorithm 1 ------------------------------------------------------------


class Agent(Protocol):
    """What the loop needs from DDPG / TD3 / SAC; `update` is their lines 12–15."""

    def explore(self, obs: torch.Tensor) -> torch.Tensor:
        """Behaviour action in [-1, 1] for a batch of observations (line 4)."""
        ...

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action in [-1, 1] (evaluation)."""
        ...

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One gradient step on one sampled batch; returns detached tensors only."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


AgentFactory = Callable[[Spaces, torch.device], Agent]


def train_offpolicy(cfg: OffPolicySettings, run: Run, make_agent: AgentFactory) -> dict[str, Any]:
    """Algorithm 1's outer loop for any `Agent`: collect, store, update on schedule, log."""
    with flush_denormals():
        return _train_offpolicy(cfg, run, make_agent)


def _train_offpolicy(cfg: OffPolicySettings, run: Run, make_agent: AgentFactory) -> dict[str, Any]:
    device = resolve_device(cfg.device)
    precision = resolve_precision(cfg.precision, device)  # of the updates' matrix products
    rng = seed_everything(cfg.seed)
    envs = make_vec_env(cfg.env, cfg.num_envs, cfg.env_kwargs)
    spaces = check_spaces(envs.single_observation_space, envs.single_action_space, run.algo,
                          cfg.env)
    n_envs, act_dim = cfg.num_envs, spaces.act_dim
    agent = make_agent(spaces, device)
    buffer = ReplayBuffer(cfg.buffer_size, (spaces.obs_dim,), (act_dim,), device=device,
                          seed=cfg.seed)

    step, episode, n_updates, since_update = run.start_step, 0, 0, 0
    returns: list[float] = []  # episodes finished since the last log line
    lengths: list[int] = []
    if run.resume_state is not None:
        state = run.resume_state
        agent.load_state_dict(state["agent"])
        buffer.load_state_dict(state["buffer"])
        set_rng_state(rng, state["rng"])
        torch.set_rng_state(state["torch_rng"])
        episode, n_updates, since_update = (int(state["episode"]), int(state["n_updates"]),
                                            int(state["since_update"]))
        returns = [float(r) for r in state["pending_returns"]]
        lengths = [int(n) for n in state["pending_lengths"]]

    def checkpoint_state() -> dict[str, Any]:
        return {"agent": agent.state_dict(), "buffer": buffer.state_dict(), "rng": rng_state(rng),
                "torch_rng": torch.get_rng_state(), "episode": episode, "n_updates": n_updates,
                "since_update": since_update, "spaces": spaces.as_state(),
                "pending_returns": list(returns), "pending_lengths": list(lengths)}

    def evaluate(at_step: int) -> dict[str, float]:
        result = evaluate_policy(make_env(cfg.env, **cfg.env_kwargs),
                                 tensor_policy(agent.act, spaces, device), cfg.eval_episodes,
                                 seed=cfg.seed)
        return run.log(at_step, {"eval/return_mean": result["return_mean"],
                                 "eval/return_std": result["return_std"]})

    obs, _ = envs.reset(seed=episode_seed(cfg.seed, episode, stream=0))
    info: dict[str, torch.Tensor] = {}
    last_ckpt, t_log, step_log = step, time.perf_counter(), step
    progress = run.progress(cfg.total_steps, run.algo)
    while step < cfg.total_steps:
        # line 4: before learning starts, uniform random actions cover the action box
        if step < cfg.learning_starts:
            act = rng.uniform(-1.0, 1.0, (n_envs, act_dim)).astype(np.float32)
        else:
            with torch.inference_mode():
                s = torch.as_tensor(obs, dtype=torch.float32, device=device).reshape(n_envs, -1)
                act = agent.explore(s).cpu().numpy()
        # lines 5–7: execute, observe, store; s' is the true final obs where an episode ended,
        # and only termination sets d = 1 (a time-limit truncation still bootstraps)
        next_obs, rew, terminated, truncated, infos = envs.step(spaces.to_env(act))
        buffer.add(obs.reshape(n_envs, -1), act, rew,
                   real_next_obs(next_obs, infos).reshape(n_envs, -1), terminated)
        obs = next_obs  # SAME_STEP autoreset: already the next episode's first obs where one ended
        step += n_envs
        since_update += n_envs
        for ep_return, ep_length in finished_episodes(infos):
            returns.append(ep_return)
            lengths.append(ep_length)
        episode_ended = bool(terminated[0] or truncated[0])
        if n_envs == 1 and episode_ended:
            # line 8, seeded by the episode index so a resumed run sees the same starts
            episode += 1
            obs, _ = envs.reset(seed=episode_seed(cfg.seed, episode, stream=0))
        elif n_envs > 1:  # the vector env reset them itself (SAME_STEP); only count them
            episode += int(np.sum(terminated | truncated))

        # lines 9–16: "time to update": utd_ratio gradient steps per env step, in bursts
        if step >= cfg.learning_starts and since_update >= cfg.update_every:
            since_update = 0
            due = int(cfg.utd_ratio * (step - cfg.learning_starts)) - n_updates
            with matmul_precision(precision):
                for _ in range(max(due, 0)):
                    # line 11 + 12–15; keeps the latest value of every metric (TD3's loss/pi
                    # appears only on its delayed steps)
                    info.update(agent.update(buffer.sample(cfg.batch_size)))
                    n_updates += 1

        if step // cfg.log_every > (step - n_envs) // cfg.log_every:
            now = time.perf_counter()
            metrics: dict[str, Any] = {**info, "charts/sps": (step - step_log) / (now - t_log),
                                       "train/updates": n_updates,
                                       # CPU seconds: a cost measure that a shared machine's
                                       # other jobs barely disturb (wall-clock sps they do)
                                       "charts/process_time": time.process_time()}
            t_log, step_log = now, step
            if returns:
                metrics["train/episode_return"] = float(np.mean(returns))
                metrics["train/episode_length"] = float(np.mean(lengths))
                returns, lengths = [], []
            run.log(step, metrics)
        # the last step is evaluated once, after the loop
        if cfg.eval_every and cfg.eval_episodes and step < cfg.total_steps and \
                step // cfg.eval_every > (step - n_envs) // cfg.eval_every:
            evaluate(step)
        if cfg.checkpoint_every and step - last_ckpt >= cfg.checkpoint_every and \
                (n_envs > 1 or episode_ended):
            last_ckpt = step
            run.save_checkpoint(step, checkpoint_state())
        progress.update(step, ret=run.last_logged.get("train/episode_return", float("nan")))
    progress.close()
    envs.close()
    run.save_checkpoint(step, checkpoint_state())
    summary: dict[str, Any] = {"steps": step, "episodes": episode, "updates": n_updates,
                               "precision": precision}
    if cfg.eval_episodes:
        summary["eval_return_mean"] = evaluate(step)["eval/return_mean"]
    return summary
