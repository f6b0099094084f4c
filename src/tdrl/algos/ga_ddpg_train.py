"""GA-DDPG's training phases on `tdrl/PandaGrasp-v0` (the math and agent: `ga_ddpg`).

One env; every episode's reset is seeded from (seed, episode, stream).
1. D_expert: `expert_episodes` DART-perturbed expert episodes (or `dataset` loaded);
2. pre-training on D_expert: BC (+ aux) actor steps, the critic joining for the last
   `pretrain_critic_updates` (the warm-up), optionally fresh optimisers afterwards;
3. online episodes, the expert driving with probability `expert_drive_prob` (DART) and the
   learner μ_θ otherwise (DAgger labels), into D_online, then `updates_per_step` × episode
   length updates on mixed batches; offline (online=false) the same number of updates;
4. model selection (`select_episodes`): validation rounds on the training objects keep the
   best deployed actor; the final evaluation runs it on `eval_split`.
Switches give the paper's ablations (benchmarks/ga_ddpg_ablations.py). ``expert=false``
fine-tunes `init_checkpoint` without any expert: no phases 1–2, every episode the learner's,
goals from hindsight, L_BC from its own successes (`self_bc`).
"""

from __future__ import annotations

import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from tdrl import checkpoint
from tdrl.algos.ga_ddpg import GADDPG, Config
from tdrl.config import save_yaml
from tdrl.envs import make_env
from tdrl.envs.grasp.expert import DartNoise, GraspExpert
from tdrl.errors import UserError
from tdrl.evaluation import episode_seed, evaluate_policy
from tdrl.grasp_data import rollout
from tdrl.logger import Progress
from tdrl.pointnet import GraspActor
from tdrl.replay.grasp import GraspReplay, MixedSampler
from tdrl.run import EpisodeStats, Every, Run
from tdrl.utils import resolve_device, rng_state, seed_everything, set_rng_state


@dataclass
class Training:
    """What the phases share: the env and its expert, the agent, both buffers, the run's
    generator and the counters a checkpoint keeps."""

    cfg: Config
    env: gym.Env
    expert: GraspExpert | None  # None with expert=false: nothing may call it
    dart: DartNoise
    agent: GADDPG
    d_expert: GraspReplay
    d_online: GraspReplay
    rng: np.random.Generator
    counters: dict[str, Any] = field(default_factory=lambda: {
        "expert_episodes": 0, "expert_successes": 0, "pretrain_done": 0, "online_episodes": 0,
        "update_credit": 0.0})

    def state(self) -> dict[str, Any]:
        """The checkpoint's `state`: agent, counters, RNG states (and buffers, if asked)."""
        out = {"agent": self.agent.state_dict(), "counters": dict(self.counters),
               "rng": rng_state(self.rng), "torch_rng": torch.get_rng_state()}
        if self.cfg.checkpoint_buffers:
            out |= {"d_expert": self.d_expert.state_dict(), "d_online": self.d_online.state_dict()}
        return out

    def restore(self, s: dict[str, Any]) -> None:
        self.agent.load_state_dict(s["agent"])
        self.counters |= s["counters"]
        if "d_expert" in s:
            self.d_expert.load_state_dict(s["d_expert"])
            self.d_online.load_state_dict(s["d_online"])
        set_rng_state(self.rng, s["rng"])
        torch.set_rng_state(s["torch_rng"])


def train(cfg: Config, run: Run) -> dict[str, Any]:
    """Phases 1–4 (resuming where a checkpoint left off); returns the run's summary."""
    t = setup(cfg, run)
    collect_expert_data(t, run)
    pretrain(t, run)
    step = online_phase(t, run)
    t.env.close()
    return finish(t, run, step)


def setup(cfg: Config, run: Run) -> Training:
    """Env, expert, agent and buffers; from `init_checkpoint` or the run's own checkpoint."""
    rng = seed_everything(cfg.seed)
    env = make_env(cfg.env, split=cfg.train_split, **{**cfg.env_kwargs, **cfg.train_env_kwargs})
    raw = env.unwrapped
    if not hasattr(raw, "ee_pose"):
        raise UserError(f"ga_ddpg needs tdrl/PandaGrasp-v0 (an expert), not {cfg.env}; use td3")
    expert = GraspExpert(env, cfg.expert_config()) if cfg.expert else None
    dim = env.observation_space["points"].shape[-1]  # 3, or 4 with the env's point_age
    agent = GADDPG(cfg, raw.config.max_translation, raw.max_rotation, resolve_device(cfg.device),
                   extra_channels=dim - 3)
    n, gp = raw.config.num_points, raw.config.include_gripper_points
    t = Training(cfg, env, expert, DartNoise(cfg.dart_sigma, cfg.dart_push_prob), agent,
                 GraspReplay(cfg.expert_buffer_size, n, gp, seed=cfg.seed + 1, point_dim=dim),
                 GraspReplay(cfg.online_buffer_size, n, gp, seed=cfg.seed + 2, point_dim=dim), rng)
    if cfg.init_checkpoint is not None and run.resume_state is None:
        init = checkpoint.load(Path(cfg.init_checkpoint), algo="ga_ddpg")
        try:
            added = agent.load_networks(init["state"]["agent"])
        except RuntimeError as e:  # shape mismatch: another point_widths / hidden widths
            raise UserError(f"init_checkpoint '{cfg.init_checkpoint}' has other network widths "
                            f"than this config; pass the same --point-widths/--actor-hidden") from e
        if added:
            print(f"tdrl: init_checkpoint '{cfg.init_checkpoint}' sees {dim - 3 - added} value(s) "
                  f"per point beyond xyz, this env {dim - 3}: its actor and critic gain {added} "
                  f"zero-initialised input column(s) in their first PointNet layer, so the "
                  f"policy starts as the checkpoint's", file=sys.stderr)
    if run.resume_state is not None:
        t.restore(run.resume_state)
    return t


def collect_expert_data(t: Training, run: Run) -> None:
    """Phase 1: D_expert. A resume without buffers in its checkpoint (checkpoint_buffers
    false) reloads the run's own saved dataset rather than training on an empty D_expert."""
    cfg, c = t.cfg, t.counters
    if t.expert is None:
        return
    saved = run.dir / "expert_dataset.pt"
    dataset = (Path(cfg.dataset) if cfg.dataset is not None
               else saved if run.resume_state is not None and saved.is_file() else None)
    if len(t.d_expert) == 0 and dataset is not None:
        t.d_expert.load_state_dict(load_expert_dataset(dataset, cfg.seed))
        return
    if len(t.d_expert) > 0 and c["expert_episodes"] >= cfg.expert_episodes:
        return
    bar = Progress(cfg.expert_episodes, "expert data", initial=c["expert_episodes"],
                   enabled=run.progress_enabled)
    while c["expert_episodes"] < cfg.expert_episodes:
        i = c["expert_episodes"]
        ep = rollout(t.env, t.expert, episode_seed(cfg.seed, i, 2), t.rng, None, t.dart, True,
                     False)
        t.d_expert.add_episode(ep)
        c["expert_episodes"] += 1
        c["expert_successes"] += int(ep.success)
        bar.update(i + 1, success=c["expert_successes"] / (i + 1))
    bar.close()
    torch.save(t.d_expert.state_dict(), saved)


def pretrain(t: Training, run: Run) -> None:
    """Phase 2: BC (+ aux) actor steps on D_expert, the critic (TD + aux) joining for the last
    pretrain_critic_updates (all of them if None); then a checkpoint."""
    cfg, c = t.cfg, t.counters
    if c["pretrain_done"] >= cfg.pretrain_updates or len(t.d_expert) == 0:  # expert=false
        return
    bar = Progress(cfg.pretrain_updates, "pretrain", initial=c["pretrain_done"],
                   enabled=run.progress_enabled)
    info: dict[str, torch.Tensor] = {}
    critic_from = (0 if cfg.pretrain_critic_updates is None
                   else max(0, cfg.pretrain_updates - cfg.pretrain_critic_updates))
    while c["pretrain_done"] < cfg.pretrain_updates:
        info |= t.agent.update(t.d_expert.sample(cfg.batch_size), lam=cfg.pretrain_lam,
                               critic=c["pretrain_done"] >= critic_from)
        c["pretrain_done"] += 1
        if c["pretrain_done"] % 200 == 0:
            bar.update(c["pretrain_done"], **info)
    bar.close()
    run.log(run.start_step, {f"pretrain/{k.split('/')[-1]}": v for k, v in info.items()})
    if cfg.online_fresh_optimizer:  # before the checkpoint, so a resume from it agrees
        t.agent.reset_optimizers()
    run.save_checkpoint(run.start_step, t.state())


def online_episode(t: Training, stats: dict[str, list[float]]) -> int:
    """One phase-3 episode into D_online, driven by the expert (DART) or by μ_θ (DAgger
    labels); appends its return, length and success to `stats`; returns its length."""
    cfg = t.cfg
    expert_drives = t.expert is not None and t.rng.random() < cfg.expert_drive_prob
    i = t.counters["online_episodes"]
    policy = None if expert_drives else t.agent.policy(cfg.action_noise if cfg.use_rl else 0.0)
    ep = rollout(t.env, t.expert, episode_seed(cfg.seed, i, 0), t.rng, policy, t.dart,
                 cfg.dagger and t.expert is not None, cfg.hindsight, cfg.dagger_label)
    if cfg.self_bc and ep.success and not expert_drives:  # its own success as a demonstration
        ep.expert_act = [a if a is not None else act for a, act in zip(ep.expert_act, ep.act,
                                                                        strict=True)]
    t.d_online.add_episode(ep)
    t.counters["online_episodes"] += 1
    stats["train/episode_return"].append(sum(ep.rew))
    stats["train/episode_length"].append(len(ep))
    stats["train/expert_success" if expert_drives else "train/learner_success"].append(
        float(ep.success))
    return len(ep)


def next_round(cfg: Config, after: int) -> int:
    """The first validation round (select_from + k · select_every) after step `after`."""
    if after < cfg.select_from:
        return cfg.select_from
    return cfg.select_from + ((after - cfg.select_from) // cfg.select_every + 1) * cfg.select_every


def online_phase(t: Training, run: Run) -> int:
    """Phase 3: episodes (or, offline, chunks of 25 steps) each followed by its updates, with
    logging, evaluation, validation rounds and checkpoints; returns the last online step."""
    cfg, agent, step = t.cfg, t.agent, run.start_step
    sampler = MixedSampler(t.d_expert, t.d_online, cfg.online_fraction)
    progress = run.progress(cfg.total_steps)
    every_log, every_ckpt = Every(cfg.log_every), Every(cfg.checkpoint_interval)
    # no periodic evaluation without episodes to evaluate (a preset's eval_every, --eval-episodes 0)
    every_eval = Every(cfg.eval_every if cfg.eval_episodes else 0)
    # rounds due before a checkpoint ran before it was saved, so a resume goes on from the last
    next_select = next_round(cfg, t.counters.get("selected_at", -1))
    stats: dict[str, list[float]] = {k: [] for k in (
        "train/episode_return", "train/episode_length", "train/learner_success",
        "train/expert_success")}
    clock, info = EpisodeStats(step), {}
    while step < cfg.total_steps:
        n_steps = online_episode(t, stats) if cfg.online else min(25, cfg.total_steps - step)
        prev, step = step, step + n_steps
        t.counters["update_credit"] += cfg.updates_per_step * n_steps
        while t.counters["update_credit"] >= 1.0:
            info |= agent.update(sampler.sample(cfg.batch_size))  # keep the last actor losses too
            t.counters["update_credit"] -= 1.0
        if every_log.due(prev, step):
            metrics: dict[str, Any] = {k: float(np.mean(v)) for k, v in stats.items() if v}
            run.log(step, metrics | info | clock.metrics(step))  # + charts/sps, process_time
            progress.update(step, **{k: v for k, v in metrics.items() if "success" in k})
            stats = {k: [] for k in stats}
        if every_eval.due(prev, step):
            run.log(step, evaluate(cfg, agent, cfg.eval_episodes))
        if cfg.select_episodes and step >= next_select:
            next_select = next_round(cfg, step)
            run.log(step, select(cfg, agent, step))
            t.counters["selected_at"] = step
        if every_ckpt.due(prev, step):
            run.save_checkpoint(step, t.state())
        run.check_stop(step, t.state)  # SIGINT / SIGTERM: checkpoint at this episode's end
    progress.close()
    return step


def finish(t: Training, run: Run, step: int) -> dict[str, Any]:
    """Phase 4: the final actor as a last candidate of model selection, the last checkpoint,
    and the deployed actor's evaluation on eval_split; returns the summary."""
    cfg, agent, c = t.cfg, t.agent, t.counters
    if cfg.select_episodes and step >= cfg.select_from and c.get("selected_at") != step:
        run.log(step, select(cfg, agent, step))
        c["selected_at"] = step
    run.save_checkpoint(step, t.state())
    summary: dict[str, Any] = {"steps": step, "updates": agent.n_updates}
    if c["expert_episodes"]:  # none when D_expert was loaded from `dataset`
        summary["expert_success"] = c["expert_successes"] / c["expert_episodes"]
    if agent.actor_deploy is not None:
        summary |= {"deployed_step": agent.deploy_step, "deployed_select": agent.deploy_score}
    if cfg.eval_episodes:
        result = evaluate(cfg, agent, cfg.eval_episodes, agent.deployed())
        run.log(step, result)
        summary |= result
    return summary


def make_eval_env(cfg: Config, render_mode: str | None = None, **kwargs: Any) -> gym.Env:
    """The env on cfg.eval_split (held-out objects) unless `split` is passed explicitly."""
    kwargs.setdefault("split", cfg.eval_split)
    return make_env(cfg.env, render_mode=render_mode, **kwargs)


def select(cfg: Config, agent: GADDPG, step: int) -> dict[str, float]:
    """One validation round of model selection: the candidate actor on select_split (the same
    episodes, evaluation seed 0, in every round and every run), kept if it scores best."""
    env = make_eval_env(cfg, split=cfg.select_split, **cfg.env_kwargs)
    result = evaluate_policy(env, agent.policy(actor=agent.candidate()), cfg.select_episodes,
                             seed=0)
    agent.keep_if_best(result["success_rate"], step)
    return {"select/success_rate": result["success_rate"],
            "select/best_success_rate": agent.deploy_score, "select/best_step": agent.deploy_step}


def evaluate(cfg: Config, agent: GADDPG, episodes: int,
             actor: GraspActor | None = None) -> dict[str, float]:
    """eval_split success of `actor` (default: the current candidate, as periodic evaluation
    tracks learning)."""
    result = evaluate_policy(make_eval_env(cfg, **cfg.env_kwargs),
                             agent.policy(actor=actor or agent.candidate()), episodes,
                             seed=cfg.seed)
    return {"eval/return_mean": result["return_mean"], "eval/return_std": result["return_std"],
            "eval/success_rate": result["success_rate"],
            "eval/success_stderr": result["success_stderr"]}


def export_policy(run_dir: str | Path, out_dir: str | Path,
                  checkpoint_file: str | Path | None = None) -> Path:
    """A small copy of a run (config.yaml, metrics.csv, its last checkpoint or
    `checkpoint_file`, without the buffers and optimiser states) that `tdrl eval` can still
    evaluate, e.g. `pretrained/ga_ddpg`."""
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    latest = (Path(checkpoint_file) if checkpoint_file is not None
              else checkpoint.latest_checkpoint(run_dir / "checkpoints"))
    if latest is None:
        raise UserError(f"'{run_dir}' has no checkpoint to export")
    payload = checkpoint.load(latest, algo="ga_ddpg")
    agent = {k: v for k, v in payload["state"]["agent"].items() if not k.endswith("_opt")}
    # the dataset path of the training machine means nothing elsewhere
    config = dict(payload["config"], checkpoint_buffers=False, dataset=None, init_checkpoint=None)
    (out_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    for name in ("metrics.csv", "meta.yaml"):
        if (run_dir / name).exists():
            shutil.copy(run_dir / name, out_dir / name)
    save_yaml(out_dir / "config.yaml", {"algo": "ga_ddpg", **config})
    return checkpoint.save(checkpoint.checkpoint_path(out_dir / "checkpoints", payload["step"]),
                           "ga_ddpg", payload["step"], {"agent": agent}, config)


def load_expert_dataset(path: Path, seed: int = 0) -> dict[str, Any]:
    """D_expert from `tdrl grasp collect`'s .npz or an earlier run's `expert_dataset.pt`."""
    from tdrl.envs.grasp.collect import as_replay_state, load_demonstrations

    if path.suffix == ".npz":
        return as_replay_state(load_demonstrations(path), seed)
    if not path.is_file():
        raise UserError(f"dataset '{path}' does not exist; pass an expert_dataset.pt of an earlier "
                        f"run or a file written by `tdrl grasp collect`")
    try:
        return torch.load(path, weights_only=True)
    except Exception as e:  # tampered or truncated: never unpickle objects, say what is wrong
        raise UserError(f"dataset '{path}' is not a readable tdrl dataset ({type(e).__name__}); "
                        f"write one with `tdrl grasp collect`") from e
