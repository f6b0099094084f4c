"""Many seeds in one process: K independent SAC, TD3, DDPG or DQN agents whose parameters are
stacked along a leading seed dimension, so that each layer of all K networks is one batched
product (`tdrl.nets.StackedLinear`, `StackedMLP`, `StackedQEnsemble`) instead of K small ones.

Written once for every family (`train_group`, `SeedGroup`, `SeedAgent`): each seed keeps its own
`_Loop` (env reset from (seed, episode), counters, NumPy generator, run dir with metrics,
evaluations, best.pt and checkpoints in the single-seed format, so `tdrl eval DIR/seed_<k>`
evaluates it like any run) and its own single-seed agent (replay buffer D sampled by its own
generator); the loops step in lockstep, and a family's `Stacked` learner acts and learns for all
seeds at once: `StackedActorCritic` here (each seed's ξ / ε from a torch.Generator of its own),
`tdrl.algos.dqn.StackedDQN` (ε-greedy coins from each seed's loop generator, as there).

What is shared is the gradient step. Each loss is one value per seed and their sum is descended;
the seeds share no parameter, so each seed gets its own gradient, and Adam, Polyak averaging and
DQN's per-seed gradient clipping are elementwise per seed, so one optimiser over stacked tensors
is K independent ones. A seed's numbers therefore do not depend on which seeds share the
process, up to the rounding of the batched kernels (tests/test_multiseed.py). The math is the
algorithm's own `update`, run on stacked tensors; nothing of it is written here.

A seed starts from the networks of the single-seed run with the same seed (built right after
seeding, as there); an actor-critic's noise draws then differ from that run's, which uses
torch's global generator.
"""

from __future__ import annotations

import functools
import signal
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch

from tdrl.config import ActorCriticConfig
from tdrl.envs.spaces import Spaces
from tdrl.errors import CheckpointError, ConfigError, UserError
from tdrl.evaluation import Policy
from tdrl.loops.actor_critic import ActorCriticAgent, Learner, LearnerFactory
from tdrl.loops.offpolicy import _Loop
from tdrl.nets import StackedMLP, StackedNets, StackedQEnsemble
from tdrl.replay import Batch, Sample, UniformSampler
from tdrl.run import Interrupted, Run
from tdrl.utils import flush_denormals, matmul_precision

# K learners in, one learner over their stacked networks out (`sac.stack_seeds`, `td3.stack_seeds`)
StackFn = Callable[[Sequence[Any], Spaces, Callable[[torch.Tensor], torch.Tensor]], Learner]

# Adam's step count: the seeds step together, so it is one value, not one per seed
SHARED_KEYS = ("step",)


class SeedNoise:
    """N(0, I) noise shaped like a (K, ...) tensor, seed k's slice drawn from seed k's own
    generator: the draws of one seed never depend on the other seeds in the process."""

    def __init__(self, generators: Sequence[torch.Generator]):
        self.generators = list(generators)

    def __call__(self, like: torch.Tensor) -> torch.Tensor:
        draws = [torch.randn(like.shape[1:], generator=g, dtype=like.dtype)
                 for g in self.generators]
        return torch.stack(draws).to(like.device)


def unstack_state(state: Any, k: int) -> Any:
    """Seed k's part of a stacked learner's state dict: every tensor indexed by k (Adam's shared
    step count copied), everything else as it is."""
    if isinstance(state, torch.Tensor):
        return state[k].clone()
    if isinstance(state, dict):
        return {key: value.clone() if key in SHARED_KEYS and isinstance(value, torch.Tensor)
                else unstack_state(value, k) for key, value in state.items()}
    if isinstance(state, (list, tuple)):
        return type(state)(unstack_state(v, k) for v in state)
    return state


def stack_states(states: Sequence[Any], path: str = "") -> Any:
    """The inverse of `unstack_state`: K seeds' state dicts as one stacked state dict. What the
    seeds share (Adam's step count, counters, hyper-parameters) must agree."""
    first = states[0]
    if isinstance(first, dict):
        return {key: _shared(states, key, f"{path}/{key}") if key in SHARED_KEYS
                else stack_states([s[key] for s in states], f"{path}/{key}") for key in first}
    if isinstance(first, torch.Tensor):
        return torch.stack(list(states))
    if isinstance(first, (list, tuple)):
        return type(first)(stack_states([s[i] for s in states], f"{path}[{i}]")
                           for i in range(len(first)))
    if any(s != first for s in states):
        raise CheckpointError(f"the seeds' checkpoints disagree on {path or 'their state'} "
                              f"({[s for s in states]}); resume the group from checkpoints "
                              f"of one step")
    return first


def _shared(states: Sequence[Any], key: str, path: str) -> Any:
    values = [s[key] for s in states]
    if any(not torch.equal(torch.as_tensor(v), torch.as_tensor(values[0])) for v in values):
        raise CheckpointError(f"the seeds' checkpoints disagree on {path}; resume the group "
                              f"from checkpoints of one step")
    return values[0]


def clip_grad_norm_per_seed(grads: Sequence[torch.Tensor], max_norm: float) -> torch.Tensor:
    """`tdrl.fast.clip_grad_norm` for each seed on its own slices g[k] of the stacked gradients:
    seed k's ‖g_k‖₂ over all its tensors is clipped to max_norm, whatever the other seeds' are
    (one norm over all seeds would let one seed's large gradient shrink every other seed's).
    Returns the (K,) norms before clipping."""
    per_tensor = [torch.linalg.vector_norm(g, dim=tuple(range(1, g.dim()))) for g in grads]
    total = torch.linalg.vector_norm(torch.stack(per_tensor), dim=0)  # (K,)
    scale = (max_norm / (total + 1e-6)).clamp_(max=1.0)
    for g in grads:
        g.mul_(scale.view(-1, *([1] * (g.dim() - 1))))
    return total


class StackedSampler:
    """K seeds' `UniformSampler`s as one: seed k's rows from its own D, drawn by its own
    generator exactly as its single-seed run draws them; every field stacked along a leading
    seed dimension: obs (K, N, |S|), act, rew, discount, idx (K, N)."""

    def __init__(self, samplers: Sequence[UniformSampler]):
        self.samplers = list(samplers)

    def sample(self, batch_size: int, gamma: float, n_step: int) -> Sample:
        samples = [s.sample(batch_size, gamma, n_step) for s in self.samplers]
        batch = Batch(*(torch.stack(column) for column in zip(*(s.batch for s in samples),
                                                              strict=True)))
        return Sample(batch, torch.stack([s.discount for s in samples]), None,
                      torch.stack([s.idx for s in samples]))


class Stacked(Protocol):
    """K seeds' learners as one, the part of a family (the actor-critics, DQN) that a `SeedGroup`
    runs: it acts and learns for all its seeds at once and hands seed k's slice of the stacked
    networks back to seed k's own agent."""

    def explore(self, obs: Sequence[np.ndarray], step: int,
                rngs: Sequence[np.random.Generator]) -> list[np.ndarray]:
        """Line 4 for every seed: obs k and rngs k are seed k's (its loop's NumPy generator)."""
        ...

    def update(self, n: int, step: int, n_updates: int) -> list[dict[str, torch.Tensor]]:
        """n gradient steps for every seed at once; returns each seed's metrics."""
        ...

    def unstack(self, k: int) -> None:
        """Seed k's own agent ← its slice of the stacked state (for its policy and checkpoint)."""
        ...


# a seed's own single-seed agent, made right after its loop seeded torch
MakeAgent = Callable[[Any, gym.vector.VectorEnv, torch.device], Any]


class SeedGroup:
    """K seeds' agents, each the single-seed agent of its algorithm (`ActorCriticAgent`,
    `DQNAgent`: its spaces, D and networks as created or as its checkpoint restored them), and one
    `Stacked` learner acting and learning for all of them (`stack`, called once every seed's loop
    exists). `noise`: each seed draws its Gaussian ξ / ε from a torch.Generator of its own,
    checkpointed with it (DQN draws none: its ε-greedy coins come from the loop's generator)."""

    def __init__(self, make_agent: MakeAgent, stack: Callable[[Sequence[SeedAgent]], Stacked],
                 noise: bool = False):
        self.make_agent, self.stack, self.noise = make_agent, stack, noise
        self.agents: list[SeedAgent] = []
        self.stacked: Any = None

    def agent_factory(self, cfg: Any) -> Callable[[gym.vector.VectorEnv, torch.device], SeedAgent]:
        """What the off-policy loop of one seed calls to make its agent (right after seeding
        torch, so the seed's networks start as its single-seed run's)."""

        def make(envs: gym.vector.VectorEnv, device: torch.device) -> SeedAgent:
            generator = torch.Generator().manual_seed(cfg.seed) if self.noise else None
            agent = SeedAgent(self, len(self.agents), self.make_agent(cfg, envs, device),
                              generator)
            self.agents.append(agent)
            return agent

        return make

    def build(self) -> None:
        """Stack the seeds' agents (as created, or as their checkpoints restored them)."""
        self.stacked = self.stack(self.agents)

    def explore(self, obs: Sequence[np.ndarray], step: int,
                rngs: Sequence[np.random.Generator]) -> list[np.ndarray]:
        return self.stacked.explore(obs, step, rngs)

    def update(self, n: int, step: int, n_updates: int) -> list[dict[str, torch.Tensor]]:
        return self.stacked.update(n, step, n_updates)

    def sync(self, k: int) -> None:
        self.stacked.unstack(k)


class SeedAgent:
    """Seed k of a `SeedGroup`, as the off-policy loop drives it: its own D, actions, policy
    and checkpoints (the single-seed format, plus its noise generator where it has one); the
    group acts and learns for all seeds at once (`train_group`)."""

    def __init__(self, group: SeedGroup, k: int, base: Any, generator: torch.Generator | None):
        self.group, self.k, self.base, self.generator = group, k, base, generator

    def random_actions(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self.base.random_actions(n, rng)

    def explore(self, obs: np.ndarray, step: int, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError("the group acts for all its seeds at once: SeedGroup.explore")

    def to_env(self, act: np.ndarray) -> np.ndarray:
        return self.base.to_env(act)

    def store(self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
              terminated: np.ndarray, truncated: np.ndarray, reset_obs: np.ndarray) -> None:
        self.base.store(obs, act, rew, next_obs, terminated, truncated, reset_obs)

    def episode_reset(self, obs: np.ndarray) -> None:
        self.base.episode_reset(obs)

    def updates_due(self, step: int, prev: int, n_updates: int) -> int:
        return self.base.updates_due(step, prev, n_updates)

    def update(self, n: int, step: int, n_updates: int) -> dict[str, torch.Tensor]:
        raise NotImplementedError("the group learns for all its seeds at once: SeedGroup.update")

    def policy(self) -> Policy:
        self.group.sync(self.k)
        return self.base.policy()  # the single-seed policy: what `tdrl eval` will run

    def state_dict(self, with_buffer: bool) -> dict[str, Any]:
        self.group.sync(self.k)
        state = self.base.state_dict(with_buffer)
        return state if self.generator is None else state | {"noise": self.generator.get_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.base.load_state_dict(state)  # the group stacks it in `build`
        if self.generator is not None:
            self.generator.set_state(state["noise"])


def train_group(cfgs: Sequence[Any], runs: Sequence[Run], group_dir: Path, group: SeedGroup,
                update_every: int = 1,
                make_envs: Callable[[Any], gym.vector.VectorEnv] | None = None,
                make_eval_env: Callable[[Any], gym.Env] | None = None) -> list[dict[str, Any]]:
    """The off-policy loop for K seeds of one config in lockstep, each seed with its own loop
    (env, counters, NumPy generator, run dir), `group` acting and learning for all of them;
    `make_envs` / `make_eval_env` as the single-seed run makes its envs from its config. Returns
    each seed's summary."""
    if any(cfg.num_envs != 1 for cfg in cfgs):
        raise ConfigError("--seeds gives each seed one env; drop --num-envs")
    with flush_denormals():
        loops = [_Loop(cfg, run, group.agent_factory(cfg),
                       functools.partial(make_envs, cfg) if make_envs else None,
                       functools.partial(make_eval_env, cfg) if make_eval_env else None,
                       update_every)
                 for cfg, run in zip(cfgs, runs, strict=True)]
        if len({loop.step for loop in loops}) != 1:
            raise CheckpointError(f"the seeds of {group_dir} resume from different steps "
                                  f"({', '.join(str(loop.step) for loop in loops)})")
        group.build()
        obs = [loop.start(f"{runs[0].algo} ×{len(loops)}") for loop in loops]
        lead = loops[0]  # every seed has the same schedule: the first one's decides
        rngs = [loop.rng for loop in loops]
        while lead.step < lead.cfg.total_steps:
            prev = lead.step
            acts: Sequence[np.ndarray | None] = (
                group.explore(obs, prev, rngs) if prev >= lead.cfg.learning_starts
                else [None] * len(loops))
            obs = [loop.env_step(o, a) for loop, o, a in zip(loops, obs, acts, strict=True)]
            for loop in loops:
                loop.step += 1
            due = lead.updates_due(prev)
            if due > 0:
                for loop, metrics in zip(loops, group.update(due, lead.step, lead.n_updates),
                                         strict=True):
                    loop.learned(metrics, due)
            for loop in loops:
                loop.after_step(prev)
            stopping = next((loop.run_ for loop in loops if loop.run_.stop_requested), None)
            if stopping is not None:  # SIGINT / SIGTERM: every seed checkpoints, then stop
                for loop in loops:
                    loop.run_.save_checkpoint(loop.step, loop.state())
                signum = stopping.signals.received or signal.SIGINT
                raise Interrupted(f"{signal.Signals(signum).name} at step {lead.step}: saved "
                                  f"every seed; continue with: tdrl train --resume {group_dir}",
                                  signum)
        return [loop.finish() for loop in loops]


# ---- the actor-critics: DDPG, TD3, SAC --------------------------------------------------


class StackedActorCritic:
    """K seeds' DDPG / TD3 / SAC learners as one (`stack`: the algorithm's `stack_seeds`), each
    seed's ξ / ε from its own generator; the math is the algorithm's own `update`."""

    def __init__(self, agents: Sequence[SeedAgent], stack: StackFn):
        bases: list[ActorCriticAgent] = [a.base for a in agents]
        if bases[0].spaces.image_keys:  # stacked layers are MLPs; CNNs per seed are not stacked
            raise UserError(f"--seeds stacks MLPs, and '{bases[0].cfg.env}' has image keys; "
                            f"train one seed per process (--seed) instead")
        self.bases = bases
        self.cfg, self.device, self.precision = bases[0].cfg, bases[0].device, bases[0].precision
        learners: list[Any] = [b.learner for b in bases]
        self.learner = stack(learners, bases[0].spaces,
                             SeedNoise([a.generator for a in agents]))  # type: ignore[misc]
        # targets, optimiser moments and counters too (the networks are stacked already)
        self.learner.load_state_dict(stack_states([lrn.state_dict() for lrn in learners]))

    def explore(self, obs: Sequence[np.ndarray], step: int,
                rngs: Sequence[np.random.Generator]) -> list[np.ndarray]:
        """Line 4 for every seed in one batched call: obs k is seed k's (1, |S|); the noise is
        each seed's torch generator's, not `rngs`."""
        with torch.inference_mode():
            s = torch.as_tensor(np.stack(obs), dtype=torch.float32, device=self.device)
            act = self.learner.explore(s.reshape(len(obs), 1, -1)).cpu().numpy()  # (K, 1, |A|)
        return list(act)

    def update(self, n: int, step: int, n_updates: int) -> list[dict[str, torch.Tensor]]:
        """Lines 11–15, n times, for every seed at once."""
        info: dict[str, torch.Tensor] = {}
        with matmul_precision(self.precision):
            for _ in range(n):
                batches = [b.buffer.sample(self.cfg.batch_size) for b in self.bases]
                batch = Batch(*(torch.stack(column) for column in zip(*batches, strict=True)))
                info.update(self.learner.update(batch))
        return [{key: value[k] for key, value in info.items()} for k in range(len(self.bases))]

    def unstack(self, k: int) -> None:
        self.bases[k].learner.load_state_dict(unstack_state(self.learner.state_dict(), k))


def train_seeds(cfgs: Sequence[ActorCriticConfig], runs: Sequence[Run], group_dir: Path,
                make_learner: Callable[[ActorCriticConfig], LearnerFactory], stack: StackFn,
                update_every: int = 1) -> list[dict[str, Any]]:
    """K seeds of a DDPG / TD3 / SAC config in lockstep; returns each seed's summary."""
    algo = runs[0].algo

    def make_agent(cfg: ActorCriticConfig, envs: gym.vector.VectorEnv,
                   device: torch.device) -> ActorCriticAgent:
        return ActorCriticAgent(cfg, algo, envs, device, make_learner(cfg))

    group = SeedGroup(make_agent, lambda agents: StackedActorCritic(agents, stack), noise=True)
    return train_group(cfgs, runs, group_dir, group, update_every)


def deterministic_stack(learner_cls: Callable[..., Learner]) -> StackFn:
    """`stack_seeds` of DDPG and TD3: μ_θ an MLP and the critics a QEnsemble per seed, no α."""

    def stack(learners: Sequence[Any], spaces: Spaces,
              randn_like: Callable[[torch.Tensor], torch.Tensor]) -> Learner:
        nets = StackedNets(StackedMLP([a.actor for a in learners]),
                           StackedQEnsemble([a.critic for a in learners]), None, randn_like)
        device = next(learners[0].actor.parameters()).device
        return learner_cls(learners[0].cfg, spaces, device, stacked=nets)

    return stack
