"""What DDPG, TD3 and SAC plug into the off-policy loop: a uniform replay buffer D of normalised
actions, the update-to-data schedule, bf16 products and the policy for evaluation.

Their math (targets, losses, update order) stays in `tdrl.algos.{ddpg,td3,sac}`: each has a
`Learner` with `explore`, `act`, `update(batch)` and state dicts; `ActorCriticAgent` wraps one
for `tdrl.loops.offpolicy.train_offpolicy`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch

from tdrl.config import ActorCriticConfig
from tdrl.envs.spaces import Spaces, check_spaces
from tdrl.evaluation import Policy
from tdrl.loops.offpolicy import tensor_policy, train_offpolicy
from tdrl.nets import deterministic_actor
from tdrl.policy import gaussian_exploration
from tdrl.replay import Batch, ReplayBuffer
from tdrl.run import Run
from tdrl.utils import matmul_precision, resolve_precision


class Learner(Protocol):
    """DDPG / TD3 / SAC: actions in [-1, 1]^|A|, `update` is their lines 12–15."""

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


LearnerFactory = Callable[[Spaces, torch.device], Learner]


class ActorCriticAgent:
    """A `Learner` with its replay buffer, as the off-policy loop drives it."""

    def __init__(self, cfg: ActorCriticConfig, algo: str, envs: gym.vector.VectorEnv,
                 device: torch.device, make_learner: LearnerFactory):
        self.cfg, self.device = cfg, device
        self.spaces = check_spaces(envs.single_observation_space, envs.single_action_space,
                                   algo, cfg.env, actions="box")
        self.precision = resolve_precision(cfg.precision, device)  # of the updates' products
        self.learner = make_learner(self.spaces, device)
        self.buffer = ReplayBuffer(cfg.buffer_size, (self.spaces.obs_dim,),
                                   (self.spaces.act_dim,), device=device, seed=cfg.seed)

    def random_actions(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, (n, self.spaces.act_dim)).astype(np.float32)

    def explore(self, obs: np.ndarray, step: int, rng: np.random.Generator) -> np.ndarray:
        with torch.inference_mode():
            s = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
            return self.learner.explore(s.reshape(len(obs), -1)).cpu().numpy()

    def to_env(self, act: np.ndarray) -> np.ndarray:
        return self.spaces.to_env(act)

    def store(self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
              terminated: np.ndarray, truncated: np.ndarray, reset_obs: np.ndarray) -> None:
        n = len(rew)
        self.buffer.add(obs.reshape(n, -1), act, rew, next_obs.reshape(n, -1), terminated)

    def episode_reset(self, obs: np.ndarray) -> None:
        pass  # D stores whole observations: nothing to replace

    def updates_due(self, step: int, prev: int, n_updates: int) -> int:
        # utd_ratio gradient steps per env step since learning started, in bursts
        return int(self.cfg.utd_ratio * (step - self.cfg.learning_starts)) - n_updates

    def update(self, n: int, step: int, n_updates: int) -> dict[str, torch.Tensor]:
        info: dict[str, torch.Tensor] = {}
        with matmul_precision(self.precision):
            for _ in range(n):  # line 11 + 12–15
                info.update(self.learner.update(self.buffer.sample(self.cfg.batch_size)))
        return info

    def policy(self) -> Policy:
        return tensor_policy(self.learner.act, self.spaces, self.device, self.learner.explore)

    def state_dict(self, with_buffer: bool) -> dict[str, Any]:
        state = {"learner": self.learner.state_dict(), "spaces": self.spaces.as_state(),
                 "with_buffer": with_buffer}
        if with_buffer:
            state["buffer"] = self.buffer.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.learner.load_state_dict(state["learner"])
        if "buffer" in state:
            self.buffer.load_state_dict(state["buffer"])


def train_actor_critic(cfg: ActorCriticConfig, run: Run, make_learner: LearnerFactory
                       ) -> dict[str, Any]:
    """Train a DDPG / TD3 / SAC learner with the shared off-policy loop."""
    precision: list[str] = []

    def make_agent(envs: gym.vector.VectorEnv, device: torch.device) -> ActorCriticAgent:
        agent = ActorCriticAgent(cfg, run.algo, envs, device, make_learner)
        precision.append(agent.precision)
        return agent

    summary = train_offpolicy(cfg, run, make_agent, update_every=cfg.update_every)
    return summary | {"precision": precision[0]}


def learner_state(payload: dict[str, Any]) -> tuple[dict[str, Any], Spaces]:
    """(learner state, spaces) of a DDPG / TD3 / SAC checkpoint payload (step_*.pt or best.pt)."""
    agent = payload["state"]["agent"] if "agent" in payload["state"] else payload["state"]
    return agent["learner"], Spaces.from_state(agent["spaces"])


def deterministic_actor_policy(payload: dict[str, Any], device: str = "cpu") -> Policy:
    """DDPG's and TD3's μ_θ(s) from a checkpoint (deterministic=False: plus the training's
    N(0, σ²) noise), rescaled to the env's action bounds."""
    cfg = payload["config"]
    state, spaces = learner_state(payload)
    actor = deterministic_actor(spaces.obs_dim, spaces.act_dim, tuple(cfg["actor_hidden"]),
                                spaces.obs_keys)
    actor.load_state_dict(state["actor"])
    actor = actor.to(device).eval()
    return tensor_policy(actor, spaces, device,
                         sample=gaussian_exploration(actor, float(cfg["action_noise"])))
