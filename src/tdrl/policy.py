"""A trained policy as users hold it: what `tdrl.load` returns and what evaluation runs.

`policy(obs)` takes one observation or a batch of them (a leading dimension), as the env gives
them (a dict for Dict observations, packed here as in training: `tdrl.envs.dict_obs`), and
returns one env action or a batch of them. `policy(obs, deterministic=False)` samples the
behaviour policy instead of the greedy / mean action: π_θ(·|s) for SAC, VPG and PPO; μ_θ(s)
plus the training's Gaussian exploration noise for DDPG and TD3; ε-greedy with the final ε for
DQN. Sampling draws from torch's global generator, so `torch.manual_seed` makes it repeatable.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from tdrl.envs.dict_obs import is_batch, pack
from tdrl.envs.spaces import Spaces
from tdrl.errors import UserError

TensorFn = Callable[[torch.Tensor], torch.Tensor]


class TrainedPolicy:
    """obs (one or a batch) → env action(s), deterministic by default.

    `mode` and `sample` map a (B, *obs_shape) tensor to (B, ...) actions in the network's
    units; `to_env` maps those to env actions (rescaled or clipped); `prepare` is what the
    observations go through first (normalisation frozen at the checkpoint)."""

    def __init__(self, spaces: Spaces, mode: TensorFn, sample: TensorFn | None = None,
                 to_env: Callable[[np.ndarray], np.ndarray] | None = None,
                 prepare: Callable[[np.ndarray], np.ndarray] | None = None,
                 device: torch.device | str = "cpu"):
        self.spaces, self.mode, self.sample = spaces, mode, sample
        self.to_env, self.device = to_env, torch.device(device)
        self.prepare = prepare or as_network_input

    def batch(self, obs: Any) -> tuple[np.ndarray, bool]:
        """(B, *obs_shape) array of `obs` and whether it was a single observation."""
        layout = self.spaces.obs_keys
        if layout and isinstance(obs, Mapping):
            single = not is_batch(layout, obs)
            packed = pack(layout, obs)
            return (packed[None] if single else packed), single
        arr = np.asarray(obs)
        shape = self.spaces.obs_shape
        if arr.shape == shape:
            return arr[None], True
        if arr.shape[1:] == shape:
            return arr, False
        if arr.size == self.spaces.obs_dim:  # e.g. (1, n) or a nested list of one observation
            return arr.reshape(1, *shape), True
        raise UserError(f"observation of shape {arr.shape}; this policy takes {shape} or a "
                        f"batch (N, {', '.join(map(str, shape))})")

    @torch.inference_mode()
    def __call__(self, obs: Any, deterministic: bool = True) -> Any:
        x, single = self.batch(obs)
        x = self.prepare(x)
        if deterministic:
            act_fn = self.mode
        elif self.sample is not None:
            act_fn = self.sample
        else:
            raise UserError("this policy has no stochastic form; call it with deterministic=True")
        act = act_fn(torch.as_tensor(x, device=self.device)).cpu().numpy()
        if self.to_env is not None:
            act = self.to_env(act)
        if self.spaces.discrete:
            act = act.astype(np.int64)
            return int(act[0]) if single else act
        return act[0] if single else act


def as_network_input(obs: np.ndarray) -> np.ndarray:
    """Images stay uint8 (the networks scale them), everything else becomes float32."""
    return obs if obs.dtype == np.uint8 else obs.astype(np.float32, copy=False)


def gaussian_exploration(actor: TensorFn, sigma: float) -> TensorFn:
    """a = clip(μ_θ(s) + ε, −1, 1), ε ~ N(0, σ²): DDPG's and TD3's behaviour policy."""

    def sample(obs: torch.Tensor) -> torch.Tensor:
        mu = actor(obs)
        return (mu + sigma * torch.randn_like(mu)).clamp(-1.0, 1.0)

    return sample


def epsilon_greedy(q_net: TensorFn, epsilon: float) -> TensorFn:
    """argmax_a Q(s, a), replaced by a uniform action with probability ε (DQN's behaviour)."""

    def sample(obs: torch.Tensor) -> torch.Tensor:
        q = q_net(obs)
        greedy = q.argmax(dim=1)
        explore = torch.rand(len(q), device=q.device) < epsilon
        return torch.where(explore, torch.randint(q.shape[1], greedy.shape, device=q.device),
                           greedy)

    return sample
