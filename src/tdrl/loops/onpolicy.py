"""The on-policy loop, written once for VPG and PPO: collect a rollout with the current policy on
SAME_STEP vector envs, hand it to the algorithm's update, log, evaluate, checkpoint.

Shapes: rollouts are time-major, (T, N, ...) with T steps of N sub-envs. `episode_end[t, i]` is 1
when sub-env i's episode ended at step t (terminated or truncated); with SAME_STEP autoreset the
observation stored at t + 1 then already belongs to the next episode.

Resume. Complete-episode rollouts (VPG's R(τ) and reward-to-go) reset every sub-env, seeded by
the update index, so a resumed run repeats the uninterrupted one exactly. Fixed-length rollouts
(GAE) carry episodes across updates: with one env each episode starts from a seeded reset and a
checkpoint keeps the actions taken since, so a resume replays them and continues exactly; with
several envs a resumed run continues from fresh seeded resets, with weights, optimisers,
normalisers and RNGs restored.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from tdrl.atari import atari_wrappers, base_env_kwargs, is_atari, make_atari_env
from tdrl.config import OnPolicyConfig
from tdrl.envs import make_env
from tdrl.envs.spaces import Spaces, check_spaces
from tdrl.envs.vector import finished_episodes, game_continues, make_vec_env, real_next_obs
from tdrl.errors import UserError
from tdrl.policy import TrainedPolicy
from tdrl.run import EpisodeStats, Every, NonFiniteError, Run, rng_states, set_rng_states
from tdrl.utils import flush_denormals, seed_everything

Tensor = torch.Tensor


class OnPolicyAgent(Protocol):
    """What the loop needs from VPG / PPO."""

    policy: Any  # a tdrl.onpolicy.StochasticPolicy
    critic: nn.Module | None  # V_φ when the estimator needs values during collection
    complete_episodes: bool  # rollouts of whole episodes (R(τ), reward-to-go)
    generator: torch.Generator  # action sampling and minibatch shuffling

    def update(self, ro: Rollout, step: int) -> dict[str, Tensor]:
        """The algorithm's update on one rollout (`step`: env steps so far, for annealing)."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def make_envs(cfg: OnPolicyConfig) -> gym.vector.VectorEnv:
    """The training envs; Atari ids get the DQN papers' pipeline (no-op starts, frame skip 4,
    84×84 grey, 4 stacked frames, a lost life terminal, rewards clipped to their sign)."""
    if is_atari(cfg.env):
        return make_vec_env(cfg.env, cfg.num_envs, base_env_kwargs(cfg.env_kwargs),
                            atari_wrappers(training=True))
    return make_vec_env(cfg.env, cfg.num_envs, cfg.env_kwargs)


def make_eval_env(cfg: OnPolicyConfig, render_mode: str | None = None, **kwargs: Any) -> gym.Env:
    """Atari: whole games with the real (unclipped) score; otherwise the plain env."""
    kwargs = {**cfg.env_kwargs, **kwargs}
    if is_atari(cfg.env):
        return make_atari_env(cfg.env, training=False, render_mode=render_mode, **kwargs)
    return make_env(cfg.env, render_mode=render_mode, **kwargs)


def train_onpolicy(cfg: OnPolicyConfig, run: Run, make_agent: Callable[[Spaces], OnPolicyAgent],
                   desc: str) -> dict[str, Any]:
    """Collect → update → log / evaluate / checkpoint until total_steps; returns the summary."""
    with flush_denormals():  # Adam's second moments decay into slow denormal floats
        return _train(cfg, run, make_agent, desc)


def _train(cfg: OnPolicyConfig, run: Run, make_agent: Callable[[Spaces], OnPolicyAgent],
           desc: str) -> dict[str, Any]:
    rng = seed_everything(cfg.seed)
    envs = make_envs(cfg)
    spaces = check_spaces(envs.single_observation_space, envs.single_action_space, run.algo,
                          cfg.env, actions="either", observations="any")
    if len(spaces.obs_shape) not in (1, 3):
        raise UserError(f"{run.algo} takes vector or (stack, H, W) image observations; "
                        f"'{cfg.env}' has shape {spaces.obs_shape}: flatten them with "
                        f"gymnasium.wrappers.FlattenObservation")
    if (len(spaces.obs_shape) == 3 or spaces.image_keys) and cfg.normalize_obs:
        raise UserError("normalize_obs standardises vector observations; images are scaled by "
                        "1/255 in the network: pass --normalize-obs false")
    agent = make_agent(spaces)
    collector = Collector(envs, spaces, cfg.seed, cfg.normalize_obs, cfg.normalize_reward,
                          cfg.gamma)
    step, iteration, stats = run.start_step, 0, EpisodeStats(run.start_step)
    if run.resume_state is not None:
        s = run.resume_state
        agent.load_state_dict(s["agent"])
        collector.load_state_dict(s["collector"])
        set_rng_states(s["rng"], rng, agent.generator)
        iteration = int(s["iteration"])
        stats.load_state_dict(s["stats"])

    def state() -> dict[str, Any]:
        return {"agent": agent.state_dict(), "collector": collector.state_dict(),
                "rng": rng_states(rng, agent.generator), "iteration": iteration,
                "stats": stats.state_dict(), "spaces": spaces.as_state()}

    def evaluate() -> dict[str, float]:
        policy = trained_policy(agent.policy, spaces, collector.obs_rms)
        return run.evaluate(step, policy, lambda: make_eval_env(cfg), cfg.eval_episodes,
                            cfg.seed)

    if not agent.complete_episodes:  # fixed-length rollouts continue episodes across updates
        if run.resume_state is not None and collector.replayable:
            collector.restore_env()  # one env: exactly where the checkpoint left it
        else:
            collector.reset(iteration)
    every_log, every_eval = Every(cfg.log_every), Every(cfg.eval_every)
    every_ckpt = Every(cfg.checkpoint_interval)
    progress = run.progress(cfg.total_steps, desc)
    while step < cfg.total_steps:
        if agent.complete_episodes:
            collector.reset(iteration)  # seeded by the update index: resume replays exactly
        ro = collector.collect(agent.policy, agent.critic, cfg.n_steps, agent.generator,
                               complete_episodes=agent.complete_episodes)
        prev, step, iteration = step, step + ro.rew.numel(), iteration + 1
        metrics: dict[str, Any] = agent.update(ro, step)
        stats.add(collector.pop_episodes())
        if every_log.due(prev, step) or step >= cfg.total_steps:
            run.log(step, metrics | {"train/updates": iteration, **stats.metrics(step)})
        if every_eval.due(prev, step) and step < cfg.total_steps:
            evaluate()
        progress.update(step, ret=run.last_logged.get("train/episode_return", 0.0))
        if every_ckpt.due(prev, step):
            run.save_checkpoint(step, state())
        run.check_stop(step, state)  # SIGINT / SIGTERM: checkpoint, then stop
    progress.close()
    envs.close()
    run.save_checkpoint(step, state())
    summary: dict[str, Any] = {"updates": iteration,
                               "train_return": run.last_logged.get("train/episode_return")}
    return summary | (evaluate() if cfg.eval_episodes else {})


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
    if rms is None:  # images stay uint8 (a quarter of the memory); the CNN scales them
        return obs if obs.dtype == np.uint8 else obs.astype(np.float32, copy=False)
    z = (obs - rms.mean) / np.sqrt(rms.var + 1e-8)
    # np.clip's Python dispatch costs more than the two ufuncs it calls, at one row per step
    return np.minimum(np.maximum(z, -clip, out=z), clip, out=z).astype(np.float32)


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

    def __init__(self, envs: gym.vector.VectorEnv, info: Spaces, seed: int,
                 normalize_observations: bool, normalize_returns: bool, gamma: float):
        self.envs, self.info, self.seed, self.gamma = envs, info, seed, gamma
        self.num_envs = envs.num_envs
        self.obs_rms = RunningMeanStd((info.obs_dim,)) if normalize_observations else None
        self.ret_rms = RunningMeanStd(()) if normalize_returns else None
        self.discounted = np.zeros(self.num_envs)  # running Σ γ^k r per sub-env, for ret_rms
        self.raw_obs: np.ndarray | None = None
        self.episodes: list[tuple[float, int]] = []  # finished (return, length) since last read
        # One env, fixed-length rollouts: every episode starts from a seeded reset and the actions
        # since are kept, so a checkpoint taken mid-episode restores the env exactly by replaying
        # them (Gymnasium envs are deterministic given the reset seed and the actions).
        self.replayable = self.num_envs == 1
        self.episode, self.episode_seed = 0, 0
        self.episode_actions: list[np.ndarray] = []

    def reset(self, reset_index: int) -> None:
        # one seed per reset index makes a complete-episode run replay exactly after resume
        self._reset_envs(_seed(self.seed, 0, reset_index))
        self.discounted[:] = 0.0

    def _reset_envs(self, seed: int) -> None:
        self.raw_obs, _ = self.envs.reset(seed=seed)
        self.episode_seed, self.episode_actions = seed, []

    def restore_env(self) -> None:
        """After a resume: the current episode's seeded reset, then its actions so far (the env
        ends where the checkpoint left it; nothing is learned from the replayed steps)."""
        self.raw_obs, _ = self.envs.reset(seed=self.episode_seed)
        for act in self.episode_actions:
            self.raw_obs = self.envs.step(act)[0]

    def observe(self, raw: np.ndarray, update: bool) -> torch.Tensor:
        if update and self.obs_rms is not None:
            self.obs_rms.update(raw)
        return torch.from_numpy(normalize_obs(raw, self.obs_rms))

    def env_action(self, act: torch.Tensor) -> np.ndarray:
        a = act.numpy()
        return self.info.clip(a)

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
            if act.is_floating_point() and not bool(torch.isfinite(act).all()):
                raise NonFiniteError("the policy's action is not finite; lower the learning rate "
                                     "(--lr) or clip gradients (--max-grad-norm)")
            env_act = self.env_action(act)
            raw_next, rew, term, trunc, infos = self.envs.step(env_act)
            if not np.isfinite(rew).all() or not np.isfinite(raw_next).all():
                raise NonFiniteError("the env returned a non-finite reward or observation during "
                                     "a rollout; check the env (nothing was trained on it)")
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
            if self.replayable and not complete_episodes:
                if ended[0] and not game_continues(infos):  # a seeded start, not the autoreset's
                    self.episode += 1
                    self._reset_envs(_seed(self.seed, 2, self.episode))
                    raw_next = self.raw_obs
                else:
                    self.episode_actions.append(env_act)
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
        actions = np.stack(self.episode_actions) if self.episode_actions else np.zeros((0,))
        return {"obs_rms": self.obs_rms.state_dict() if self.obs_rms else None,
                "ret_rms": self.ret_rms.state_dict() if self.ret_rms else None,
                "discounted": self.discounted.copy(), "episode": self.episode,
                "episode_seed": self.episode_seed, "episode_actions": actions}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if self.obs_rms is not None and state.get("obs_rms"):
            self.obs_rms.load_state_dict(state["obs_rms"])
        if self.ret_rms is not None and state.get("ret_rms"):
            self.ret_rms.load_state_dict(state["ret_rms"])
        self.discounted = np.asarray(state["discounted"], np.float64).copy()
        self.episode, self.episode_seed = int(state["episode"]), int(state["episode_seed"])
        actions = np.asarray(state["episode_actions"])
        self.episode_actions = [a for a in actions] if actions.ndim > 1 else []


def _seed(*entropy: int) -> int:
    return int(np.random.SeedSequence(list(entropy)).generate_state(1)[0])


def _complete_mask(cols: dict[str, torch.Tensor]) -> torch.Tensor:
    """1 up to each sub-env's last episode end, 0 after it (an unfinished tail is never used)."""
    ended = torch.maximum(cols["terminated"], cols["truncated"])  # (T, N)
    # steps at or before the last end: the number of ends from t onwards is > 0
    ends_from_t = torch.flip(torch.cumsum(torch.flip(ended, [0]), 0), [0])
    return (ends_from_t > 0).float()


def trained_policy(policy: nn.Module, info: Spaces, obs_rms: RunningMeanStd | None
                   ) -> TrainedPolicy:
    """π_θ for evaluation and `tdrl.load`: the mode action (argmax / clipped mean), or with
    deterministic=False a sample a ~ π_θ(·|s), the observations normalised as frozen here."""

    def prepare(raw: np.ndarray) -> np.ndarray:
        return normalize_obs(raw if raw.dtype == np.uint8 else raw.astype(np.float64), obs_rms)

    def sample(obs: Tensor) -> Tensor:
        return policy.sample(obs, torch.default_generator)[0]

    return TrainedPolicy(info, policy.mode, sample, None if info.discrete else info.clip, prepare)


def rms_from_state(state: dict[str, Any] | None) -> RunningMeanStd | None:
    if not state:
        return None
    rms = RunningMeanStd()
    rms.load_state_dict({k: (v.numpy() if isinstance(v, torch.Tensor) else v)
                         for k, v in state.items()})
    return rms
