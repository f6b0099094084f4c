"""GA-DDPG: goal-auxiliary actor-critic for 6D grasping from point clouds (Wang, Xiang, Yang,
Mousavian & Fox, CoRL 2021, arXiv 2010.00824, Sec. 3), on `tdrl/PandaGrasp-v0`.

    L_POSE(T̂, T) = 1/|P| Σ_p ‖T̂ p − T p‖₁            p ∈ the 6 gripper control points
    L_BC        = L_POSE(Δ(μ_θ(s)), Δ(a*))             a* the expert's label (DAgger on learner s)
    L_AUX       = L_POSE(ĝ(s), g)                      g the goal grasp relative to the EE
    L_π         = (1 − λ) L_BC + λ (−Q_φ1(s, μ_θ(s))) + w L_AUX^π
                  (q_norm: Q_φ1 / mean_batch |Q_φ1|, no gradient through the mean, TD3+BC)
    a'          = clip(μ_θtarg(s') + clip(ε, −c, c), −1, 1)              TD3 target smoothing
    y           = r + γ (1 − d) min_i Q_φi,targ(s', a')                  clipped double-Q
    L_Q         = Σ_i smoothL1(Q_φi(s, a), y) + L_AUX^Q

Poses. Δ(a) = [[R(a_rot · 15°), a_trans · 3 cm], [0, 1]] is the EE-frame delta an action
commands; the goal heads predict a translation and a 6D rotation (`geometry_torch`). The goal
is predicted, never an input. The training phases (expert data, BC pre-training, critic
warm-up, online DAgger episodes, model selection) are in `ga_ddpg_train`; docs/ga_ddpg.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F

from tdrl.algos.td3 import smoothed_target_action, td3_target
from tdrl.config import TorchRunConfig, run_defaults
from tdrl.envs.grasp import geometry_torch as gt
from tdrl.envs.grasp.expert import ExpertConfig
from tdrl.envs.grasp.objects import SPLITS
from tdrl.errors import ConfigError
from tdrl.evaluation import Policy
from tdrl.nets import frozen_copy, polyak_update
from tdrl.pointnet import ACT_DIM, GraspActor, GraspCritic, extra_point_channels, widen_point_input
from tdrl.replay.grasp import GraspBatch, obs_to_tensors


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of x over the rows where mask = 1 (0 if none: a batch without labels adds no loss)."""
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


def pose_loss(rot_pred: torch.Tensor, t_pred: torch.Tensor, rot: torch.Tensor, t: torch.Tensor,
              points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """L_POSE: mean over the control points p (P, 3) of ‖(R̂ p + t̂) − (R p + t)‖₁, averaged over
    the labelled rows (mask (B,)). Metres; one number for translation and rotation errors."""
    return masked_mean(gt.control_point_distance(rot_pred, t_pred, rot, t, points), mask)


def bc_loss(act: torch.Tensor, b: GraspBatch, points: torch.Tensor, max_translation: float,
            max_rotation: float) -> torch.Tensor:
    """L_BC = L_POSE(Δ(μ_θ(s)), Δ(a*)) on the rows with an expert label; act (B, 6)."""
    rot, t = gt.action_to_pose(act, max_translation, max_rotation)
    rot_star, t_star = gt.action_to_pose(b.expert_act, max_translation, max_rotation)
    return pose_loss(rot, t, rot_star, t_star, points, b.has_expert)


def aux_loss(goal_pred: torch.Tensor, b: GraspBatch, points: torch.Tensor) -> torch.Tensor:
    """L_AUX = L_POSE(ĝ, g) on the rows with a goal label; goal_pred (B, 9) from a goal head."""
    rot, t = gt.goal_to_pose(goal_pred)
    return pose_loss(rot, t, b.goal[:, :3, :3], b.goal[:, :3, 3], points, b.has_goal)


def q_normalised(q_pi: torch.Tensor) -> torch.Tensor:
    """Q / mean|Q| with the mean held constant (TD3+BC): the gradient no longer grows with Q's
    scale, so λ means the same whatever the rewards."""
    return q_pi / q_pi.detach().abs().mean().clamp_min(1e-3)


def actor_objective(l_bc: torch.Tensor, q_pi: torch.Tensor, l_aux: torch.Tensor,
                    lam: float, aux_weight: float = 1.0) -> torch.Tensor:
    """L_π = (1 − λ) L_BC + λ (−mean Q_φ1(s, μ_θ(s))) + w L_AUX^π."""
    return (1.0 - lam) * l_bc - lam * q_pi.mean() + aux_weight * l_aux


def critic_objective(q: torch.Tensor, y: torch.Tensor, l_aux: torch.Tensor) -> torch.Tensor:
    """L_Q = Σ_i smoothL1(Q_φi(s, a), y) + L_AUX^Q; q (2, B), y (B,). Smooth-L1 as the paper
    has it, so not TD3's squared-error `q_loss`."""
    return F.smooth_l1_loss(q, y.expand_as(q), reduction="none").mean(dim=1).sum() + l_aux


@dataclass(frozen=True)
@run_defaults(env="tdrl/PandaGrasp-v0", env_kwargs={"num_points": 256, "include_gripper_points": True},
              total_steps=20_000, eval_episodes=50, log_every=500, checkpoint_every=5_000)
class Config(TorchRunConfig):
    """`total_steps` counts online env steps (offline: updates); `env_kwargs` holds no `split`
    (train_split / eval_split do); `num_envs` must be 1."""

    train_split: str = "train"
    """Object split of the training env (expert data and online episodes)."""
    eval_split: str = "test"
    """Held-out object split of evaluation (also `tdrl eval`'s default without --split)."""
    train_env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Env options of the training env only, over env_kwargs (expert data, online episodes),
    e.g. motion=handover,motion_prob=0.7; evaluation, model selection and `tdrl eval` of the
    run see env_kwargs alone."""
    expert_episodes: int = 3_000
    """Offline expert episodes in D_expert (phase 1)."""
    dataset: str | None = None
    """A D_expert to load instead of collecting: a run's `expert_dataset.pt`, a collect .npz."""
    init_checkpoint: str | None = None
    """A ga_ddpg checkpoint whose actor and critic (and their targets) to start from, e.g. a
    BC run's; optimisers, counters and buffers start fresh. The widths must match."""
    expert_tilts_deg: tuple[float, ...] = (0.0, 20.0, 35.0)
    """Approach tilts of the expert's goal set (`ExpertConfig.tilts_deg`; every tilt > 0 at 8
    azimuths): (0,) keeps only top-down grasps. Data, DAgger and goal labels all use it."""
    dart_sigma: float = 0.1
    """DART: std of Gaussian noise on executed expert actions (labels stay clean)."""
    dart_push_prob: float = 0.05
    """DART: probability per expert step of a uniform random push instead."""
    pretrain_updates: int = 20_000
    """Gradient steps on D_expert before the online phase (phase 2)."""
    pretrain_critic_updates: int | None = None
    """How many of the last pretrain_updates also train the critic (TD + aux), at policy_delay;
    the ones before are BC (+ aux) actor steps. None (or ≥ pretrain_updates): all of them. BC
    7k then a 2k critic warm-up scored best of the schedules tried (RESULTS_ga_ddpg.md)."""
    pretrain_lam: float = 0.0
    """λ during pre-training: 0 pre-trains the actor by BC (+ aux) alone, as the paper does; a
    Q fitted on expert data alone rewards out-of-data actions, and λ(−Q) would follow it."""
    online: bool = True
    """Collect online episodes (false: offline BC/RL on D_expert only)."""
    expert: bool = True
    """false: no expert at all, to fine-tune `init_checkpoint` on objects without one: no
    D_expert (no dataset, no pre-training), the learner drives every online episode, no DAgger
    labels; goals come from hindsight alone (critic + aux), L_BC from `self_bc`."""
    self_bc: bool = False
    """BC labels from the learner's own successful episodes: a*_t = its executed a_t wherever
    the expert gave none (the self-supervised part of expert-free fine-tuning)."""
    expert_drive_prob: float = 0.5
    """Probability that the expert (with DART noise) drives an online episode."""
    dagger: bool = True
    """Expert labels (action and goal) on learner-driven states."""
    dagger_label: Literal["expert", "approach"] = "expert"
    """Action label on learner-driven states: "expert" what the expert would do (back to the
    pre-grasp off the approach corridor), "approach" onto the approach axis at the EE's own
    depth, never backing off (`expert.approach_target`). Expert-driven steps keep their own."""
    hindsight: bool = True
    """Goal = final EE pose of a successful episode where no expert goal label exists."""
    use_rl: bool = True
    """TD3 critic and the λ(−Q) actor term (false: behaviour cloning only)."""
    act_with_target: bool = False
    """Deploy μ_θtarg, the Polyak average of μ_θ (μ_θ still drives the learner's episodes):
    +3 points held-out success for the preset's last online updates (RESULTS_ga_ddpg.md)."""
    select_episodes: int = 0
    """Model selection: from select_from on, every select_every online steps and at the end, the
    deployed actor plays this many select_split episodes; the best becomes the run's policy."""
    select_split: str = "train"
    """Object split of the validation episodes (never the held-out objects)."""
    select_every: int = 3_000
    """Online env steps between validation rounds (at the next episode end)."""
    select_from: int = 0
    """First online env step of a validation round."""
    actor_aux: bool = True
    """Goal-auxiliary loss on the actor's head."""
    actor_aux_weight: float = 1.0
    """w of L_AUX^π (the paper: 1). The head shares the actor's encoder with L_BC; at w = 1
    its loss is about twice L_BC's, and at 0.25 it cost BC + DAgger 2.2 points instead of 5.2."""
    critic_aux: bool = True
    """Goal-auxiliary loss on the critic's head."""
    online_fraction: float = 0.5
    """Share of every batch drawn from D_online (the rest from D_expert)."""
    lam: float = 0.2
    """λ: weight of −Q against L_BC in the actor loss."""
    q_norm: bool = False
    """Q / mean|Q| in the actor loss (TD3+BC); L_BC is in metres (≈ 0.02), so λ ≈ 0.005–0.02."""
    gamma: float = 0.95
    """Discount factor γ."""
    rho: float = 0.995
    """Polyak factor ρ of the actor, critic and both encoders' targets."""
    actor_lr: float = 3e-4
    """Adam step size of the actor (encoder and heads)."""
    critic_lr: float = 3e-4
    """Adam step size of the critic (encoder and heads)."""
    online_fresh_optimizer: bool = False
    """Fresh Adam optimisers (no moments, step 0) when pre-training ends, so the online phase
    does not inherit the moments of the expert-only gradients (as from init_checkpoint)."""
    point_widths: tuple[int, ...] = (32, 64, 128)
    """Widths of the per-point MLP of each PointNet encoder."""
    actor_hidden: tuple[int, ...] = (256,)
    """Hidden widths of the actor's action and goal heads."""
    critic_hidden: tuple[int, ...] = (256,)
    """Hidden widths of each Q head and the critic's goal head."""
    critic_fusion: Literal["early", "late"] = "early"
    """Where the critic sees a: broadcast to every point (early) or after the pool (late)."""
    action_noise: float = 0.1
    """σ of Gaussian exploration noise on learner actions (RL only)."""
    target_noise: float = 0.2
    """σ̃ of TD3's target policy smoothing noise."""
    noise_clip: float = 0.5
    """c: the smoothing noise is clipped to [−c, c]."""
    policy_delay: int = 2
    """Critic steps per actor and target update (TD3)."""
    batch_size: int = 64
    """Transitions per gradient step."""
    updates_per_step: float = 1.0
    """Gradient steps per online env step (done after each episode)."""
    expert_buffer_size: int = 100_000
    """Capacity of D_expert."""
    online_buffer_size: int = 100_000
    """Capacity of D_online (oldest steps are overwritten)."""
    checkpoint_buffers: bool = True
    """Store both buffers in checkpoints (exact resume; large files)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.num_envs != 1:
            raise ConfigError("ga_ddpg runs one env (the expert labels it); pass --num-envs 1")
        if "split" in self.env_kwargs or "split" in self.train_env_kwargs:
            raise ConfigError("put the split in train_split / eval_split, not env_kwargs; "
                              "pass --train-split train --eval-split test")
        for name in ("expert_drive_prob", "online_fraction", "lam", "pretrain_lam", "gamma"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.actor_aux_weight < 0.0:
            raise ConfigError(f"actor_aux_weight must be >= 0, got {self.actor_aux_weight}; pass "
                              f"--actor-aux-weight 0.25")
        if not 0.0 <= self.rho < 1.0:
            raise ConfigError(f"rho must be in [0, 1), got {self.rho}; pass --rho 0.995")
        if not self.expert and (self.init_checkpoint is None or self.dataset is not None):
            raise ConfigError("expert=false fine-tunes a trained policy without expert data; "
                              "pass --init-checkpoint CKPT and no --dataset")
        if self.expert and self.expert_episodes < 1 and self.dataset is None:
            raise ConfigError("D_expert would be empty; pass --expert-episodes N or --dataset FILE")
        for name in ("train_split", "eval_split", "select_split"):
            if getattr(self, name) not in SPLITS:  # before hours of training, not after
                raise ConfigError(f"{name} '{getattr(self, name)}' is not an object split; use "
                                  f"one of {', '.join(SPLITS)}")
        if self.select_episodes < 0 or self.select_every < 1 or self.select_from < 0:
            raise ConfigError("select_episodes and select_from must be >= 0 and select_every >= "
                              "1; pass --select-episodes 200 --select-every 3000")
        if self.select_episodes and self.select_split == self.eval_split:
            raise ConfigError(f"select_split '{self.select_split}' is the evaluation split: the "
                              f"held-out objects would pick the policy; pass --select-split train")
        for name in ("batch_size", "expert_buffer_size", "online_buffer_size", "policy_delay"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if min(self.pretrain_updates, self.pretrain_critic_updates or 0, self.updates_per_step) < 0:
            raise ConfigError("pretrain_updates, pretrain_critic_updates (or null: all) and "
                              "updates_per_step must be >= 0")
        try:
            self.expert_config()
        except ValueError as e:
            raise ConfigError(f"expert_tilts_deg: {e}; pass --expert-tilts-deg 0") from None
        for name in ("point_widths", "actor_hidden", "critic_hidden"):
            if not getattr(self, name) or min(getattr(self, name)) < 1:
                raise ConfigError(f"{name} must list positive widths; pass --{name.replace('_', '-')} 64")

    def expert_config(self) -> ExpertConfig:
        """The expert's settings this config asks for (its goal set's approach tilts)."""
        return ExpertConfig(tilts_deg=tuple(self.expert_tilts_deg))


def _descend(opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


class GADDPG:
    """Actor (encoder, action head, goal head), critic (encoder, twin Q, goal head), targets."""

    _MODULES = ("actor", "critic", "actor_targ", "critic_targ", "actor_opt", "critic_opt")

    def __init__(self, cfg: Config, max_translation: float, max_rotation: float,
                 device: torch.device | str = "cpu", extra_channels: int = 0):
        """`extra_channels`: per-point values beyond xyz in the observation (1 with the env's
        point_age)."""
        self.cfg, self.max_t, self.max_r = cfg, max_translation, max_rotation
        self.extra_channels = extra_channels
        self.actor = GraspActor(cfg.point_widths, cfg.actor_hidden, extra_channels).to(device)
        self.critic = GraspCritic(cfg.point_widths, cfg.critic_hidden, cfg.critic_fusion,
                                  extra_channels).to(device)
        # targets copy the encoders too (the public code's had none)
        self.actor_targ, self.critic_targ = frozen_copy(self.actor), frozen_copy(self.critic)
        self.reset_optimizers()
        self.control_points = gt.gripper_control_points(device)  # P of L_POSE
        self.n_updates = 0
        # model selection: the best validated copy of the deployed actor, its score and step
        self.actor_deploy: GraspActor | None = None
        self.deploy_score, self.deploy_step = -1.0, -1

    def reset_optimizers(self) -> None:
        """Fresh Adam optimisers for actor and critic (no moments, step 0)."""
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), self.cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), self.cfg.critic_lr)

    def critic_step(self, b: GraspBatch) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        with torch.no_grad():  # y is a fixed regression target; TD3's own a' and y, unchanged
            mu_next = self.actor_targ(b.next_obs)
            a2 = smoothed_target_action(mu_next, cfg.target_noise * torch.randn_like(mu_next),
                                        cfg.noise_clip)
            y = td3_target(b.rew, b.terminated, self.critic_targ(b.next_obs, a2), cfg.gamma)
        q, goal_pred = self.critic.q_and_goal(b.obs, b.act)
        l_aux = aux_loss(goal_pred, b, self.control_points) if cfg.critic_aux else torch.zeros(())
        loss = critic_objective(q, y, l_aux)
        _descend(self.critic_opt, loss)
        return {"loss/q": loss.detach() - l_aux.detach(), "loss/critic_aux": l_aux.detach(),
                "debug/q1_mean": q[0].detach().mean(), "debug/y_mean": y.mean()}

    def actor_step(self, b: GraspBatch, lam: float) -> dict[str, torch.Tensor]:
        act, goal_pred = self.actor.act_and_goal(b.obs)
        l_bc = bc_loss(act, b, self.control_points, self.max_t, self.max_r)
        l_aux = aux_loss(goal_pred, b, self.control_points) if self.cfg.actor_aux else torch.zeros(())
        q_pi = q_term = torch.zeros(())
        if lam > 0.0:
            self.critic.requires_grad_(False)  # freeze φ: the π-step leaves critic grads alone
            q_pi = self.critic(b.obs, act)[0]
            q_term = q_normalised(q_pi) if self.cfg.q_norm else q_pi
        loss = actor_objective(l_bc, q_term, l_aux, lam, self.cfg.actor_aux_weight)
        _descend(self.actor_opt, loss)
        self.critic.requires_grad_(True)
        return {"loss/bc": l_bc.detach(), "loss/actor_aux": l_aux.detach(),
                "loss/pi": loss.detach(), "debug/q_pi": q_pi.detach().mean()}

    def update(self, b: GraspBatch, lam: float | None = None, critic: bool = True
               ) -> dict[str, torch.Tensor]:
        """One critic step (RL) and, every policy_delay-th update, one actor step (weight λ,
        cfg.lam unless given) and the Polyak updates of all four networks (encoders included).
        critic=False (or use_rl=false): one BC (+ aux) actor step, λ = 0, the critic untouched."""
        self.n_updates += 1
        info: dict[str, torch.Tensor] = {}
        rl = self.cfg.use_rl and critic
        if rl:
            info |= self.critic_step(b)
            if self.n_updates % self.cfg.policy_delay:
                return info
        lam = self.cfg.lam if lam is None else lam
        info |= self.actor_step(b, lam if rl else 0.0)
        polyak_update(self.actor_targ, self.actor, self.cfg.rho)
        if rl:
            polyak_update(self.critic_targ, self.critic, self.cfg.rho)
        return info

    def candidate(self) -> GraspActor:
        """The actor a run would deploy now: μ_θtarg with act_with_target, else μ_θ."""
        return self.actor_targ if self.cfg.act_with_target else self.actor

    def deployed(self) -> GraspActor:
        """The run's policy: the validation-selected actor where model selection kept one."""
        return self.candidate() if self.actor_deploy is None else self.actor_deploy

    def keep_if_best(self, score: float, step: int) -> bool:
        """Model selection: keep a frozen copy of the candidate when its validation score is at
        least the best so far (a tie goes to the later, longer-trained actor)."""
        if score < self.deploy_score:
            return False
        self.actor_deploy = frozen_copy(self.candidate())
        self.deploy_score, self.deploy_step = float(score), int(step)
        return True

    def policy(self, noise: float = 0.0, actor: GraspActor | None = None) -> Policy:
        """a = μ(s) (+ N(0, noise²), clipped) for one observation; μ = `actor`, μ_θ by default."""
        actor = self.actor if actor is None else actor

        def act(obs: dict[str, np.ndarray]) -> np.ndarray:
            with torch.no_grad():
                a = actor(obs_to_tensors(obs, self.control_points.device))[0]
                if noise > 0.0:
                    a = (a + noise * torch.randn_like(a)).clamp(-1.0, 1.0)
            return a.cpu().numpy()
        return act

    def state_dict(self) -> dict[str, Any]:
        state = {**{k: getattr(self, k).state_dict() for k in self._MODULES},
                 "n_updates": self.n_updates}
        if self.actor_deploy is not None:
            state |= {"actor_deploy": self.actor_deploy.state_dict(),
                      "deploy_score": self.deploy_score, "deploy_step": self.deploy_step}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for k in self._MODULES:
            getattr(self, k).load_state_dict(state[k])
        self.n_updates = int(state["n_updates"])
        self.load_deployed(state)

    def load_deployed(self, state: dict[str, Any]) -> None:
        """The model-selection pick of an agent state, where it has one."""
        if "actor_deploy" in state:
            self.actor_deploy = frozen_copy(self.actor)
            self.actor_deploy.load_state_dict(state["actor_deploy"])
            self.deploy_score = float(state["deploy_score"])
            self.deploy_step = int(state["deploy_step"])

    def load_networks(self, state: dict[str, Any]) -> int:
        """Actor, critic and targets from an agent state; optimisers and counters stay fresh.
        A state trained on fewer per-point channels is widened with zero weights for the new
        ones (`widen_point_input`), so the networks compute what they computed before; returns
        how many channels were added."""
        fused = ACT_DIM if self.cfg.critic_fusion == "early" else 0
        added = self.extra_channels - extra_point_channels(state["actor"])
        for k in ("actor", "critic", "actor_targ", "critic_targ"):
            sub = state[k]
            if added > 0:
                have = extra_point_channels(sub, fused if k.startswith("critic") else 0)
                sub = widen_point_input(sub, self.extra_channels - have)
            getattr(self, k).load_state_dict(sub)
        return max(added, 0)


def load_policy(payload: dict[str, Any], device: str = "cpu") -> Policy:
    """The run's deterministic policy for one observation dict: the validation-selected actor
    where model selection kept one, else μ_θtarg with act_with_target, else μ_θ."""
    cfg, state = payload["config"], payload["state"]["agent"]
    weights = ("actor_deploy" if "actor_deploy" in state
               else "actor_targ" if cfg.get("act_with_target", False) else "actor")
    actor = GraspActor(tuple(cfg["point_widths"]), tuple(cfg["actor_hidden"]),
                       extra_point_channels(state[weights]))
    actor.load_state_dict(state[weights])
    actor.to(device).eval()

    def policy(obs: dict[str, np.ndarray]) -> np.ndarray:
        with torch.no_grad():
            return actor(obs_to_tensors(obs, device))[0].cpu().numpy()
    return policy


def __getattr__(name: str) -> Any:
    """The phases live in `ga_ddpg_train`, which imports this module: found here (PEP 562) for
    the registry's `tdrl.algos.ga_ddpg.train`, whichever module is imported first."""
    if name in ("train", "make_eval_env", "export_policy", "load_expert_dataset"):
        from tdrl.algos import ga_ddpg_train

        return getattr(ga_ddpg_train, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
