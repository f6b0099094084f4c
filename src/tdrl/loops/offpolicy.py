"""The off-policy loop, written once for DQN, DDPG, TD3 and SAC: their Algorithm 1's lines 3–8 and
17–18 (collect with the current policy, store (s, a, r, s', d) in D, reset at episode ends,
decide when it is "time to update"), plus logging, evaluation, best.pt and checkpoints.

The algorithm modules keep the math: an `OffPolicyAgent` owns its networks, optimisers and
replay memory, and its `update` is the paper's inner loop. The loop owns the schedule.

Resume. With `num_envs == 1` every episode's reset is seeded from (seed, episode), and a
checkpoint holds the agent (networks, optimisers, replay), the loop's counters, every RNG state
and the env actions since the episode's reset: a resume replays those actions from the seeded
reset (Gymnasium envs are deterministic given both), so a resumed CPU run repeats the
uninterrupted one exactly, evaluations and best.pt included, wherever the checkpoint fell (the
periodic ones and the one written on SIGINT / SIGTERM). With several envs the vector env resets
its sub-envs itself; a resumed run continues from fresh resets (cut episodes end as truncations).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch

from tdrl.config import OffPolicyConfig
from tdrl.envs import make_env
from tdrl.envs.spaces import Spaces
from tdrl.envs.vector import finished_episodes, game_continues, make_vec_env, real_next_obs
from tdrl.evaluation import Policy, episode_seed
from tdrl.policy import TrainedPolicy
from tdrl.run import (
    EpisodeStats,
    Every,
    Run,
    check_env_values,
    non_finite,
    rng_states,
    set_rng_states,
)
from tdrl.utils import flush_denormals, resolve_device, seed_everything


class OffPolicyAgent(Protocol):
    """What the loop needs from an off-policy algorithm. Actions are in the agent's own form
    (DQN: action indices; DDPG/TD3/SAC: the normalised box [-1, 1]^|A|)."""

    def random_actions(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Uniform random actions for n envs (line 4 before learning starts)."""
        ...

    def explore(self, obs: np.ndarray, step: int, rng: np.random.Generator) -> np.ndarray:
        """Behaviour actions for a batch of observations (line 4)."""
        ...

    def to_env(self, act: np.ndarray) -> np.ndarray:
        """The actions as the env takes them."""
        ...

    def store(self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
              terminated: np.ndarray, truncated: np.ndarray, reset_obs: np.ndarray) -> None:
        """Line 6: put the transitions into D; `next_obs` is the true s' where an episode ended,
        `reset_obs` what the env returned (already the next episode's first observation)."""
        ...

    def episode_reset(self, obs: np.ndarray) -> None:
        """The loop reset the envs itself (seeded); `obs` replaces the autoreset observation."""
        ...

    def updates_due(self, step: int, prev: int, n_updates: int) -> int:
        """How many gradient steps are due now (called when the update schedule fires)."""
        ...

    def update(self, n: int, step: int, n_updates: int) -> dict[str, torch.Tensor]:
        """Lines 11–15, n times; returns detached tensors only (the loop logs them)."""
        ...

    def policy(self) -> Policy:
        """The deterministic policy for evaluation (greedy / mean action)."""
        ...

    def state_dict(self, with_buffer: bool) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


AgentFactory = Callable[[gym.vector.VectorEnv, torch.device], OffPolicyAgent]


def train_offpolicy(cfg: OffPolicyConfig, run: Run, make_agent: AgentFactory,
                    make_envs: Callable[[], gym.vector.VectorEnv] | None = None,
                    make_eval_env: Callable[[], gym.Env] | None = None,
                    update_every: int = 1) -> dict[str, Any]:
    """Algorithm 1's outer loop for any `OffPolicyAgent`; returns the run's summary."""
    with flush_denormals():  # Adam's second moments decay into slow denormal floats
        loop = _Loop(cfg, run, make_agent, make_envs, make_eval_env, update_every)
        return loop.run()


def tensor_policy(actor_fn: Callable[[torch.Tensor], torch.Tensor], spaces: Spaces,
                  device: torch.device | str = "cpu",
                  sample: Callable[[torch.Tensor], torch.Tensor] | None = None) -> TrainedPolicy:
    """A DDPG / TD3 / SAC actor as a policy: observations (one or a batch) in, env actions out,
    deterministic; `sample` (normalised actions too) is what deterministic=False draws."""
    return TrainedPolicy(spaces, actor_fn, sample, spaces.to_env, device=device)


def game_scores(infos: dict[str, Any]) -> list[float]:
    """Real scores of the Atari games that ended this step (SAME_STEP: in `final_info`)."""
    final = infos.get("final_info", {})
    if "_game_score" not in final:
        return []
    return [float(x) for x in final["game_score"][final["_game_score"]]]


class _Loop:
    """One run's state between steps; `run()` is the loop itself."""

    def __init__(self, cfg: OffPolicyConfig, run: Run, make_agent: AgentFactory,
                 make_envs: Callable[[], gym.vector.VectorEnv] | None,
                 make_eval_env: Callable[[], gym.Env] | None, update_every: int):
        self.cfg, self.run_ = cfg, run
        self.device = resolve_device(cfg.device)
        self.rng = seed_everything(cfg.seed)
        self.envs = make_envs() if make_envs else make_vec_env(cfg.env, cfg.num_envs,
                                                               cfg.env_kwargs)
        self.make_eval_env = make_eval_env or (lambda: make_env(cfg.env, **cfg.env_kwargs))
        self.agent = make_agent(self.envs, self.device)
        self.every_update, self.every_log = Every(update_every), Every(cfg.log_every)
        self.every_eval, self.every_ckpt = Every(cfg.eval_every), Every(cfg.checkpoint_interval)
        self.step, self.episode, self.n_updates = run.start_step, 0, 0
        self.stats = EpisodeStats(self.step)
        self.scores: list[float] = []
        self.metrics: dict[str, torch.Tensor] = {}
        self.learn_from = cfg.learning_starts
        # one env: the env actions since its last seeded reset, so that a checkpoint taken
        # mid-episode restores the env exactly by replaying them (see `restore_env`)
        self.episode_actions: list[np.ndarray] = []
        self.reset_seed = episode_seed(cfg.seed, 0, stream=0)
        if run.resume_state is not None:
            self._restore(run.resume_state)

    def _restore(self, state: dict[str, Any]) -> None:
        self.agent.load_state_dict(state["agent"])
        loop = state["loop"]
        set_rng_states(loop["rng"], self.rng)
        self.episode, self.n_updates = int(loop["episode"]), int(loop["n_updates"])
        self.stats.load_state_dict(loop["stats"])
        self.scores = [float(s) for s in loop["scores"]]
        actions = np.asarray(loop["episode_actions"])
        self.episode_actions = list(actions) if actions.ndim > 1 else []
        self.reset_seed = int(loop["reset_seed"])
        if not state["agent"].get("with_buffer", True):
            # D starts empty without a saved buffer: refill it before updating again
            self.learn_from = self.step + max(self.cfg.learning_starts, self.cfg.batch_size)

    def state(self) -> dict[str, Any]:
        return {"agent": self.agent.state_dict(self.cfg.save_buffer),
                "loop": {"rng": rng_states(self.rng), "episode": self.episode,
                         "n_updates": self.n_updates, "stats": self.stats.state_dict(),
                         "scores": list(self.scores),
                         "episode_actions": np.stack(self.episode_actions)
                         if self.episode_actions else np.zeros((0,)),
                         "reset_seed": self.reset_seed}}

    def reset(self) -> np.ndarray:
        # line 8, seeded by the episode index so a resumed run sees the same starts
        self.reset_seed = episode_seed(self.cfg.seed, self.episode, stream=0)
        obs, _ = self.envs.reset(seed=self.reset_seed)
        self.agent.episode_reset(obs)
        self.episode_actions = []
        return obs

    def restore_env(self) -> np.ndarray:
        """After a resume mid-episode (one env): the last seeded reset, then the actions since;
        the agent and D are already as the checkpoint left them, so nothing is stored."""
        obs, _ = self.envs.reset(seed=self.reset_seed)
        for act in self.episode_actions:
            obs = self.envs.step(act)[0]
        return obs

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.step < self.cfg.learning_starts:  # line 4: uniform actions cover the space
            return self.agent.random_actions(self.cfg.num_envs, self.rng)
        return self.agent.explore(obs, self.step, self.rng)

    def env_step(self, obs: np.ndarray, act: np.ndarray | None = None) -> np.ndarray:
        """Lines 4–8 for all envs, with `act` where the caller chose the actions (many seeds
        act in one batched call: `tdrl.loops.multiseed`); returns the next observation (a
        single env is reset here, seeded, where its episode ended)."""
        act = self.act(obs) if act is None else act
        if act.dtype.kind == "f" and not np.isfinite(act).all():  # a diverged actor, not the env
            raise non_finite(self.step, "the policy's action", "parameters", self.run_.dir)
        # lines 5–7: execute, observe, store; s' is the true final obs where an episode ended,
        # and only termination sets d = 1 (a time-limit truncation still bootstraps)
        next_obs, rew, terminated, truncated, infos = self.envs.step(self.agent.to_env(act))
        real_next = real_next_obs(next_obs, infos)
        check_env_values(self.step, rew, real_next, self.run_.dir)  # never store a NaN
        self.agent.store(obs, act, rew, real_next, terminated, truncated, next_obs)
        self.stats.add(finished_episodes(infos))
        self.scores += game_scores(infos)
        ended = bool(terminated[0] or truncated[0])
        if self.cfg.num_envs == 1:
            if ended:
                self.episode += 1
            if ended and not game_continues(infos):
                return self.reset()
            # a lost Atari life: the autoreset went on with the same game, as it should
            self.episode_actions.append(self.agent.to_env(act))
        # several envs: SAME_STEP autoreset already started the next episodes; count them
        self.episode += int(np.sum(terminated | truncated))
        return next_obs

    def updates_due(self, prev: int) -> int:
        """Line 9: "if it's time to update", how many gradient steps the agent says are due."""
        if self.step < self.learn_from or not self.every_update.due(prev, self.step):
            return 0
        return self.agent.updates_due(self.step, prev, self.n_updates)

    def learned(self, metrics: dict[str, torch.Tensor], n: int) -> None:
        # keeps the latest value of every metric (TD3's loss/pi is only on delayed steps)
        self.metrics.update(metrics)
        self.n_updates += n

    def learn(self, prev: int) -> None:
        """Lines 9–16: the gradient steps that are due now."""
        due = self.updates_due(prev)
        if due > 0:
            self.learned(self.agent.update(due, self.step, self.n_updates), due)

    def log(self) -> None:
        out: dict[str, Any] = {k: v for k, v in self.metrics.items() if k != "td_abs"}
        out |= {"train/updates": self.n_updates, **self.stats.metrics(self.step)}
        if self.scores:
            out["train/game_score"] = float(np.mean(self.scores))
            self.scores = []
        self.run_.log(self.step, out)

    def evaluate(self) -> dict[str, float]:
        best = (lambda: self.agent.state_dict(False)) if self.cfg.save_best else None
        return self.run_.evaluate(self.step, self.agent.policy(), self.make_eval_env,
                                  self.cfg.eval_episodes, self.cfg.seed, best)

    def start(self, desc: str | None = None) -> np.ndarray:
        """The first observation (the env as the checkpoint left it, or a seeded reset); starts
        the progress display and the clocks."""
        obs = self.restore_env() if self.episode_actions else self.reset()
        self.progress = self.run_.progress(self.cfg.total_steps, desc or self.run_.algo)
        self.t0, self.cpu0, self.step0 = time.perf_counter(), time.process_time(), self.step
        return obs

    def after_step(self, prev: int) -> None:
        """Log, evaluate and checkpoint where (prev, step] crosses their schedules."""
        if self.every_log.due(prev, self.step):
            self.log()
        # the last step is evaluated once, after the loop
        if self.every_eval.due(prev, self.step) and self.step < self.cfg.total_steps:
            self.evaluate()
        if self.every_ckpt.due(prev, self.step):
            self.run_.save_checkpoint(self.step, self.state())
        self.progress.update(self.step, ret=self.run_.last_logged.get("train/episode_return",
                                                                      float("nan")))

    def run(self) -> dict[str, Any]:
        obs = self.start()
        while self.step < self.cfg.total_steps:
            prev = self.step
            obs = self.env_step(obs)
            self.step += self.cfg.num_envs
            self.learn(prev)
            self.after_step(prev)
            self.run_.check_stop(self.step, self.state)  # SIGINT / SIGTERM: checkpoint, stop
        return self.finish()

    def finish(self) -> dict[str, Any]:
        """The final checkpoint and evaluation; the run's summary."""
        cfg, run = self.cfg, self.run_
        self.progress.close()
        self.envs.close()
        run.save_checkpoint(self.step, self.state())
        steps = self.step - self.step0
        summary: dict[str, Any] = {
            "steps": self.step, "episodes": self.episode, "updates": self.n_updates,
            "sps": steps / max(time.perf_counter() - self.t0, 1e-9),
            # per second of this process's CPU time: what other jobs on the machine barely move
            "cpu_sps": steps / max(time.process_time() - self.cpu0, 1e-9)}
        if cfg.eval_episodes:
            summary |= self.evaluate()
        return summary | run.best_summary()
