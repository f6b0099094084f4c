"""GA-DDPG: goal-auxiliary actor-critic for 6D grasping from point clouds (Wang, Xiang, Yang,
Mousavian & Fox, CoRL 2021), on `tdrl/PandaGrasp-v0`.

    L_POSE(T̂, T) = 1/|P| Σ_p ‖T̂ p − T p‖₁            p ∈ the 6 gripper control points
    L_BC        = L_POSE(Δ(μ_θ(s)), Δ(a*))             a* the expert's label (DAgger on learner s)
    L_AUX^π     = L_POSE(ĝ_θ(s), g)                    g the goal grasp relative to the EE
    L_π         = (1 − λ) L_BC + λ (−Q_φ1(s, μ_θ(s))) + L_AUX^π
                  (q_norm: Q_φ1 / mean_batch |Q_φ1|, no gradient through the mean, TD3+BC)
    a'          = clip(μ_θtarg(s') + clip(ε, −c, c), −1, 1)              TD3 target smoothing
    y           = r + γ (1 − d) min_i Q_φi,targ(s', a')                  clipped double-Q
    L_Q         = Σ_i smoothL1(Q_φi(s, a), y) + L_AUX^Q,  L_AUX^Q = L_POSE(ĝ_φ(s, a), g)

Poses. Δ(a) = [[R(a_rot · 15°), a_trans · 3 cm], [0, 1]] is the EE-frame delta an action
commands (Rodrigues of the rotation vector, as in `geometry.action_to_delta`); the goal heads
predict a translation and a 6D rotation (Gram–Schmidt). The goal is predicted, never an input.

Phases of `train` (one env, episodes seeded from (seed, episode)): (1) collect
`expert_episodes` DART-perturbed expert episodes into D_expert (or load `dataset`); (2)
`pretrain_updates` gradient steps on D_expert; (3) online episodes, the expert driving with
probability `expert_drive_prob`, into D_online, with `updates_per_step` × episode-length updates
on mixed batches after each episode; with `select_episodes`, validation rounds on the
training objects pick the deployed actor (model selection). Switches give the paper's
ablations (docs/ga_ddpg.md).
"""

from __future__ import annotations

import copy
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

from tdrl import checkpoint
from tdrl.config import check_run_settings, save_yaml
from tdrl.envs import make_env
from tdrl.envs.grasp import geometry as geo
from tdrl.envs.grasp.expert import DartNoise, ExpertConfig, GraspExpert
from tdrl.envs.grasp.objects import SPLITS
from tdrl.errors import ConfigError, UserError
from tdrl.evaluation import Policy, episode_seed, evaluate_policy
from tdrl.grasp_data import GraspBatch, GraspReplay, MixedSampler, PointObs, obs_to_tensors, rollout
from tdrl.logger import Progress
from tdrl.nets import polyak_update
from tdrl.pointnet import GraspActor, GraspCritic
from tdrl.run import Run
from tdrl.utils import resolve_device, rng_state, seed_everything, set_rng_state

# ---- pose math (torch, batched, differentiable) ------------------------------------------


def skew(v: torch.Tensor) -> torch.Tensor:
    """[v]× (B, 3, 3) of vectors (B, 3)."""
    z = torch.zeros_like(v[:, 0])
    return torch.stack([z, -v[:, 2], v[:, 1], v[:, 2], z, -v[:, 0], -v[:, 1], v[:, 0], z],
                       dim=1).view(-1, 3, 3)


def rotvec_to_matrix(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues: R = I + (sin θ/θ) K + ((1 − cos θ)/θ²) K², K = [w]×; (B, 3) → (B, 3, 3).
    Taylor terms below 1e-4 rad keep the gradient finite at w = 0."""
    theta2 = (w * w).sum(dim=1, keepdim=True)[..., None]  # (B, 1, 1)
    theta = theta2.clamp_min(1e-12).sqrt()
    small = theta < 1e-4
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2.clamp_min(1e-12))
    k = skew(w)
    return torch.eye(3, dtype=w.dtype, device=w.device) + a * k + b * (k @ k)


def rot6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """6D rotation (B, 6) → R (B, 3, 3) by Gram–Schmidt of its two columns (Zhou et al. 2019)."""
    b1 = F.normalize(x[:, :3], dim=1)
    a2 = x[:, 3:6]
    b2 = F.normalize(a2 - (b1 * a2).sum(dim=1, keepdim=True) * b1, dim=1)
    return torch.stack([b1, b2, torch.cross(b1, b2, dim=1)], dim=2)


def action_to_pose(act: torch.Tensor, max_translation: float, max_rotation: float
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """Δ(a) as (R (B, 3, 3), t (B, 3)): the EE-frame delta a normalised action commands."""
    return rotvec_to_matrix(act[:, 3:] * max_rotation), act[:, :3] * max_translation


def matrix_to_rotvec(rot: torch.Tensor) -> torch.Tensor:
    """Rotation vector θ·axis (B, 3) of rotation matrices (B, 3, 3), θ in [0, π]. The axis
    comes from the antisymmetric part, or near θ = π (where that part vanishes) from the
    symmetric one, R + Rᵀ − 2 cos θ I = 2 (1 − cos θ) axis axisᵀ."""
    cos = ((rot.diagonal(dim1=1, dim2=2).sum(dim=1) - 1.0) / 2.0).clamp(-1.0, 1.0)
    theta = torch.acos(cos)
    sin_axis = 0.5 * torch.stack([rot[:, 2, 1] - rot[:, 1, 2], rot[:, 0, 2] - rot[:, 2, 0],
                                  rot[:, 1, 0] - rot[:, 0, 1]], dim=1)  # sin θ · axis
    sin = torch.sin(theta)
    general = sin_axis * torch.where(sin > 1e-6, theta / sin.clamp_min(1e-6),
                                     1.0 + theta * theta / 6.0)[:, None]
    sym = 0.5 * (rot + rot.transpose(1, 2)) - cos[:, None, None] * torch.eye(
        3, dtype=rot.dtype, device=rot.device)  # (1 − cos θ) axis axisᵀ
    column = sym.diagonal(dim1=1, dim2=2).argmax(dim=1)
    axis = F.normalize(sym[torch.arange(len(rot), device=rot.device), :, column], dim=1)
    axis = axis * torch.where((axis * sin_axis).sum(dim=1) < 0.0, -1.0, 1.0)[:, None]
    return torch.where((cos < -0.9)[:, None], axis * theta[:, None], general)


def approach_action(goal: torch.Tensor, expert: ExpertConfig, max_translation: float,
                    max_rotation: float) -> torch.Tensor:
    """The goal-directed action label (B, 6) towards goals g = T_ee⁻¹ T_grasp (B, 4, 4): the
    batched `expert.approach_target` (into the grasp inside its approach corridor, else onto
    the approach axis at the EE's own depth, oriented like the grasp) scaled into [-1, 1] as
    `geometry.delta_to_action` does (translation and rotation shrunk together)."""
    rot, t = goal[:, :3, :3], goal[:, :3, 3]
    ee_in_grasp = -(rot.transpose(1, 2) @ t[:, :, None])[:, :, 0]  # the EE seen from the grasp
    lateral, along = ee_in_grasp[:, :2].norm(dim=1), ee_in_grasp[:, 2]
    angle = matrix_to_rotvec(rot).norm(dim=1)
    corridor = ((lateral < expert.corridor_radius)
                & (angle < np.deg2rad(expert.corridor_angle_deg))
                & (along > -expert.standoff - 0.03) & (along < 0.01))
    depth = along.clamp(-expert.standoff, 0.0)
    t_target = torch.where(corridor[:, None], t, t + rot[:, :, 2] * depth[:, None])
    raw = torch.cat([t_target / max_translation, matrix_to_rotvec(rot) / max_rotation], dim=1)
    return raw / raw.abs().amax(dim=1, keepdim=True).clamp_min(1.0)


def control_point_rms_from_ee(goal: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """RMS distance (B,) of the control points (P, 3) at the EE and at goals (B, 4, 4): the
    expert's nearness (`geometry.control_point_rms`)."""
    at_goal = points @ goal[:, :3, :3].transpose(1, 2) + goal[:, None, :3, 3]
    return (at_goal - points).square().sum(dim=2).mean(dim=1).sqrt()


def turn_about_wrist(b: GraspBatch, max_angle: float, share: float, expert: ExpertConfig,
                     max_translation: float, max_rotation: float, points: torch.Tensor
                     ) -> GraspBatch:
    """The batch as if the wrist had been turned about the EE's z axis before each state:
    on a random `share` of the rows with an expert goal, by φ ~ U(−max_angle, max_angle).

    The object cloud turns by R_z(φ) in the EE frame and so does the goal, g' = R_z(φ) g; of
    g' and its finger-swapped twin g' R_z(π) the one the expert would pick (nearer by
    control-point RMS) is kept, and the action label becomes `approach_action` towards it.
    A wrist turn is a state the robot can be in (the cloud is accumulated in the world frame,
    so it only rotates), and the labelled rotation then covers every turn of the wrist, not
    just the few the expert's own paths pass through: behaviour cloning alone learns where
    to move but not which way to turn (benchmarks/RESULTS_ga_ddpg.md, session 5). The
    executed action, reward and s' are left alone: this batch serves the actor step only.
    """
    n = len(b.act)
    turned = (b.has_expert * b.has_goal > 0.0) & (torch.rand(n, device=b.act.device) < share)
    phi = torch.where(turned, (2.0 * torch.rand(n, device=b.act.device) - 1.0) * max_angle, 0.0)
    cos, sin, zero, one = phi.cos(), phi.sin(), torch.zeros_like(phi), torch.ones_like(phi)
    rz = torch.stack([cos, -sin, zero, zero, sin, cos, zero, zero, zero, zero, one, zero,
                      zero, zero, zero, one], dim=1).view(n, 4, 4)
    goal = rz @ b.goal
    twin = goal * torch.tensor([-1.0, -1.0, 1.0, 1.0], device=goal.device)  # g' R_z(π)
    nearer_twin = (control_point_rms_from_ee(twin, points)
                   < control_point_rms_from_ee(goal, points)) & turned
    goal = torch.where(nearer_twin[:, None, None], twin, goal)
    label = approach_action(goal, expert, max_translation, max_rotation)
    obs = b.obs._replace(points=b.obs.points @ rz[:, :3, :3].transpose(1, 2))
    return b._replace(obs=obs, goal=goal,  # rows not turned: φ = 0, g' = g
                      expert_act=torch.where(turned[:, None], label, b.expert_act))


def goal_to_pose(goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Goal-head output (B, 9) = (t, 6D rotation) → (R, t)."""
    return rot6d_to_matrix(goal[:, 3:]), goal[:, :3]


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of x over the rows where mask = 1 (0 if none: a batch without labels adds no loss)."""
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


def pose_loss(rot_pred: torch.Tensor, t_pred: torch.Tensor, rot: torch.Tensor, t: torch.Tensor,
              points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """L_POSE: mean over the control points p (P, 3) of ‖(R̂ p + t̂) − (R p + t)‖₁, averaged over
    the labelled rows (mask (B,)). Metres; one number for translation and rotation errors."""
    pred = points @ rot_pred.transpose(1, 2) + t_pred[:, None]  # (B, P, 3)
    target = points @ rot.transpose(1, 2) + t[:, None]
    return masked_mean((pred - target).abs().sum(dim=2).mean(dim=1), mask)


def td_target(rew: torch.Tensor, terminated: torch.Tensor, q_targ_next: torch.Tensor,
              gamma: float) -> torch.Tensor:
    """y = r + γ (1 − d) min_i Q_φi,targ(s', a'); q_targ_next (2, B) → (B,)."""
    return rew + gamma * (1.0 - terminated) * q_targ_next.min(dim=0).values


def actor_objective(l_bc: torch.Tensor, q_pi: torch.Tensor, l_aux: torch.Tensor,
                    lam: float, aux_weight: float = 1.0) -> torch.Tensor:
    """L_π = (1 − λ) L_BC + λ (−mean Q_φ1(s, μ_θ(s))) + w L_AUX^π."""
    return (1.0 - lam) * l_bc - lam * q_pi.mean() + aux_weight * l_aux


def critic_objective(q: torch.Tensor, y: torch.Tensor, l_aux: torch.Tensor) -> torch.Tensor:
    """L_Q = Σ_i smoothL1(Q_φi(s, a), y) + L_AUX^Q; q (2, B), y (B,)."""
    return F.smooth_l1_loss(q, y.expand_as(q), reduction="none").mean(dim=1).sum() + l_aux


def conservative_penalty(q_off: torch.Tensor, q_data: torch.Tensor) -> torch.Tensor:
    """CQL's gap (Kumar et al. 2020, Eq. 2, with a fixed sampling distribution ν):
    Σ_i (E_s E_{a∼ν(s)} Q_φi(s, a) − E_{(s, a)∼D} Q_φi(s, a)); q_off, q_data (2, B)."""
    return (q_off.mean(dim=1) - q_data.mean(dim=1)).sum()


def critic_pick(critic: torch.nn.Module, obs: PointObs, mu: torch.Tensor, eps: torch.Tensor
                ) -> torch.Tensor:
    """argmax over {μ, μ + ε_1, …, μ + ε_{K−1}} (clipped to [−1, 1]) of min_i Q_φi(s, ·):
    the action a critic rates best near μ(s). obs a batch of one, mu (1, 6), eps (K − 1, 6);
    returns (6,). Candidate 0 is μ itself, so the pick never rates below it."""
    cand = torch.cat([mu, (mu + eps).clamp(-1.0, 1.0)])
    k = len(cand)
    many = PointObs(obs.points.expand(k, -1, -1), obs.time_left.expand(k, -1),
                    None if obs.gripper_points is None else obs.gripper_points.expand(k, -1, -1))
    q = critic(many, cand).min(dim=0).values  # (K,)
    return cand[int(q.argmax())]


# ---- config ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Config:
    env: str = "tdrl/PandaGrasp-v0"
    """Gymnasium id of the grasping env (needs the grasp extra: pip install 'tdrl[grasp]')."""
    env_kwargs: dict[str, Any] = field(default_factory=lambda: {
        "num_points": 256, "include_gripper_points": True})
    """Keyword arguments of the env (not `split`: see train_split / eval_split)."""
    train_split: str = "train"
    """Object split of the training env (expert data and online episodes)."""
    eval_split: str = "test"
    """Held-out object split of evaluation (also `tdrl eval`'s default without --split)."""
    seed: int = 0
    """Seed of networks, noise, replay sampling and every episode reset."""
    total_steps: int = 20_000
    """Online env steps (phase 3); with online=false, the same number of extra updates."""
    expert_episodes: int = 3_000
    """Offline expert episodes in D_expert (phase 1)."""
    dataset: str | None = None
    """A D_expert file (`expert_dataset.pt` of an earlier run) to load instead of collecting."""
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
    """How many of the last pretrain_updates also train the critic (TD + aux), at TD3's
    policy_delay; the ones before are BC (+ aux) actor steps, one per update, as with
    use_rl=false. None (or ≥ pretrain_updates): every pretrain update trains the critic, so a
    preset's value still works with a smaller --pretrain-updates. BC first then a short critic
    warm-up is the recipe measured best (RESULTS session 2/3: BC 7k, then 2k warm-up)."""
    pretrain_lam: float = 0.0
    """λ during pre-training: 0 pre-trains the actor by BC (+ aux) alone, as the paper does;
    the critic still learns TD (+ aux). A Q fitted on expert-only data rewards out-of-data
    actions, and λ(−Q) then pulls the actor away from the demonstrations."""
    online: bool = True
    """Collect online episodes (false: offline BC/RL on D_expert only)."""
    expert_drive_prob: float = 0.5
    """Probability that the expert (with DART noise) drives an online episode."""
    dagger: bool = True
    """Expert labels (action and goal) on learner-driven states."""
    dagger_label: Literal["expert", "approach"] = "expert"
    """Action label on learner-driven states: "expert" what the expert would do there (back to
    the pre-grasp when off the approach corridor), "approach" the goal-directed label that
    corrects onto the approach axis at the EE's own depth and never backs off
    (`expert.approach_target`). Expert-driven steps keep the expert's own label."""
    hindsight: bool = True
    """Goal = final EE pose of a successful episode where no expert goal label exists."""
    use_rl: bool = True
    """TD3 critic and the λ(−Q) actor term (false: behaviour cloning only)."""
    act_with_target: bool = False
    """Deploy the target actor μ_θtarg, the Polyak average of μ_θ (ρ per actor step), as the
    policy: evaluation, `tdrl eval`, videos and exported runs. μ_θ itself still drives the
    learner's online episodes (with exploration noise). Averaging smooths the swings of the
    last updates (RESULTS session 6)."""
    select_episodes: int = 0
    """Model selection on validation episodes: from select_from online steps on, every
    select_every steps (and at the end), the deployed actor (μ_θtarg with act_with_target, else
    μ_θ) plays this many episodes on select_split, and the best-scoring one is kept as the
    run's deployed policy (evaluation, `tdrl eval`, videos, export). 0: the last actor."""
    select_split: str = "train"
    """Object split of the validation episodes: the training objects (held-out test objects
    must not pick the policy), with reset seeds apart from the training episodes'."""
    select_every: int = 3_000
    """Online env steps between validation rounds (at the next episode end)."""
    select_from: int = 0
    """First online env step of a validation round."""
    wrist_turn_deg: float = 0.0
    """Augment the actor's batches with wrist turns up to ± this many degrees about the EE's
    z axis (`turn_about_wrist`: cloud and goal turned, the action label recomputed as the
    goal-directed `approach` label); 0 turns nothing."""
    wrist_turn_share: float = 0.5
    """Share of the expert-labelled rows of each actor batch that wrist_turn_deg turns."""
    actor_aux: bool = True
    """Goal-auxiliary loss on the actor's head."""
    actor_aux_weight: float = 1.0
    """w: weight of the actor's goal-auxiliary loss, L_π = (1 − λ) L_BC − λ Q + w L_AUX^π (the
    paper: 1). The head shares the actor's encoder with L_BC, and at w = 1 its loss (≈ 0.02–0.03
    m) is about twice L_BC's (RESULTS session 9); a smaller w lets L_BC lead the encoder (at
    0.25 the head cost BC + DAgger 2.2 points instead of 5.2, RESULTS session 10)."""
    critic_aux: bool = True
    """Goal-auxiliary loss on the critic's head."""
    online_fraction: float = 0.5
    """Share of every batch drawn from D_online (the rest from D_expert)."""
    lam: float = 0.2
    """λ: weight of −Q against L_BC in the actor loss."""
    q_norm: bool = False
    """Divide Q_φ1(s, μ_θ(s)) in the actor loss by its batch mean |Q| (no gradient), as TD3+BC
    does, so the −Q term has unit scale whatever the rewards; L_BC is in metres (≈ 0.02), so
    λ then wants to be ≈ 0.005–0.02."""
    gamma: float = 0.95
    """Discount factor γ."""
    rho: float = 0.995
    """Polyak factor ρ of the actor, critic and both encoders' targets."""
    actor_lr: float = 3e-4
    """Adam step size of the actor (encoder and heads)."""
    critic_lr: float = 3e-4
    """Adam step size of the critic (encoder and heads)."""
    online_fresh_optimizer: bool = False
    """Start both Adam optimisers afresh (no moment estimates, step count 0) when pre-training
    ends, before its checkpoint, so the online phase does not inherit second-moment estimates
    of the expert-only BC and TD gradients. Runs started from `init_checkpoint` always have
    fresh optimisers; this gives a one-command run the same start."""
    online_lr_decay: bool = False
    """Decay both step sizes linearly from actor_lr / critic_lr to 0 over the online phase
    (phase 3; pre-training runs at the full step size). Tried against the within-run swings of
    held-out success (up to 15 points per 1k online steps): they remained, and 6k decayed steps
    scored no better than 3k constant ones (benchmarks/RESULTS_ga_ddpg.md, session 4)."""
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
    conservative_alpha: float = 0.0
    """α of a conservative term in the critic loss, α · `conservative_penalty`: Q_φi is pushed
    down at ν(s) = μ_θ(s) + N(0, conservative_sigma²) (clipped, one sample per state) and up
    at the batch's actions. Without it the critic extrapolates off the data's actions: its
    best of 16 actions around μ(s) (σ = 0.1) ends episodes sooner and succeeds less often than
    μ(s), at γ = 0.95 and at γ = 1 (benchmarks/RESULTS_ga_ddpg.md, sessions 7 and 8), and the
    actor's −λQ term follows that gradient. 0 turns it off (the paper's critic)."""
    conservative_sigma: float = 0.1
    """σ of ν's Gaussian perturbation of μ_θ(s) (conservative_alpha)."""
    probe_prob: float = 0.0
    """Critic-guided probes (not in the paper): on learner-driven online episodes, each step
    with this probability executes the critic's favourite of `probe_candidates` actions around
    μ_θ(s) (`critic_pick`: μ_θ(s) and μ_θ(s) + N(0, probe_sigma²), scored by min_i Q_φi)
    instead of μ_θ(s); the DAgger label of the step stays the expert's. The critic's best of 16
    at σ = 0.1 succeeds less often than μ(s) (RESULTS sessions 7 and 8): its over-estimates sit
    on actions no episode tried. A probe tries them, followed by the learner's own recovery, so
    the real outcome enters D_online and TD corrects Q where the −λQ gradient pointed wrong.
    The decisions and candidates come from a generator seeded per episode (stream 3), so the
    rest of the run draws the same numbers as without probes. 0: μ_θ(s) at every step.
    `probe_pick` random takes a uniform candidate instead (the control); session 12 measured
    it level with the critic's pick in GA-DDPG (RESULTS)."""
    probe_candidates: int = 16
    """K: candidates a probe scores, μ_θ(s) included."""
    probe_sigma: float = 0.1
    """σ of the candidates' Gaussian perturbation of μ_θ(s) (normalised action units)."""
    probe_pick: Literal["critic", "random"] = "critic"
    """How a probe chooses among its candidates: the critic's favourite (`critic_pick`), or one
    drawn uniformly (a control: the same off-path states and DAgger labels without the critic's
    choice; needs no critic, so it also runs with use_rl: false)."""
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
    device: str = "cpu"
    """cpu, cuda, cuda:N or auto."""
    num_envs: int = 1
    """Must be 1 (the expert labels one simulator)."""
    eval_episodes: int = 50
    """Episodes on eval_split at the end (0: none)."""
    eval_every: int = 0
    """Evaluate every this many online env steps (0: only at the end)."""
    log_every: int = 500
    """Log losses and episode stats every this many online env steps."""
    checkpoint_every: int = 5_000
    """Checkpoint every this many online env steps, at an episode end (0: only at the end)."""
    threads: int = 1
    """Torch intra-op threads (0 keeps torch's default)."""

    def __post_init__(self) -> None:
        check_run_settings(self)
        if self.num_envs != 1:
            raise ConfigError("ga_ddpg runs one env (the expert labels it); pass --num-envs 1")
        if "split" in self.env_kwargs:
            raise ConfigError("put the split in train_split / eval_split, not env_kwargs; "
                              "pass --train-split train --eval-split test")
        for name in ("expert_drive_prob", "online_fraction", "lam", "pretrain_lam", "gamma",
                     "wrist_turn_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if not 0.0 <= self.wrist_turn_deg <= 180.0:
            raise ConfigError(f"wrist_turn_deg must be in [0, 180] degrees, got "
                              f"{self.wrist_turn_deg}; pass --wrist-turn-deg 90")
        if self.actor_aux_weight < 0.0:
            raise ConfigError(f"actor_aux_weight must be >= 0, got {self.actor_aux_weight}; pass "
                              f"--actor-aux-weight 0.25")
        if not 0.0 <= self.probe_prob <= 1.0 or self.probe_candidates < 2 or self.probe_sigma <= 0:
            raise ConfigError(f"probe_prob must be in [0, 1], probe_candidates >= 2 and "
                              f"probe_sigma > 0, got {self.probe_prob}, {self.probe_candidates} "
                              f"and {self.probe_sigma}; pass --probe-prob 0.1")
        if self.probe_prob > 0.0 and self.probe_pick == "critic" and not self.use_rl:
            raise ConfigError("critic-picked probes need the critic (use_rl: true); pass "
                              "--probe-pick random or --probe-prob 0")
        if self.conservative_alpha < 0.0 or self.conservative_sigma <= 0.0:
            raise ConfigError(f"conservative_alpha must be >= 0 and conservative_sigma > 0, got "
                              f"{self.conservative_alpha} and {self.conservative_sigma}; pass "
                              f"--conservative-alpha 0.1 --conservative-sigma 0.1")
        if not 0.0 <= self.rho < 1.0:
            raise ConfigError(f"rho must be in [0, 1), got {self.rho}; pass --rho 0.995")
        if self.expert_episodes < 1 and self.dataset is None:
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
        if self.pretrain_updates < 0 or self.updates_per_step < 0 or self.eval_every < 0:
            raise ConfigError("pretrain_updates, updates_per_step and eval_every must be >= 0")
        if self.pretrain_critic_updates is not None and self.pretrain_critic_updates < 0:
            raise ConfigError(f"pretrain_critic_updates must be >= 0 (or null: all), got "
                              f"{self.pretrain_critic_updates}")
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


# ---- the agent ---------------------------------------------------------------------------


def frozen_copy(module: torch.nn.Module) -> torch.nn.Module:
    """A target copy (encoder included): moved only by Polyak averaging, never by gradients."""
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


class GADDPG:
    """Actor (encoder, action head, goal head), critic (encoder, twin Q, goal head), targets."""

    def __init__(self, cfg: Config, max_translation: float, max_rotation: float,
                 device: torch.device | str = "cpu"):
        self.cfg, self.max_t, self.max_r = cfg, max_translation, max_rotation
        self.actor = GraspActor(cfg.point_widths, cfg.actor_hidden).to(device)
        self.critic = GraspCritic(cfg.point_widths, cfg.critic_hidden, cfg.critic_fusion).to(device)
        self.actor_targ, self.critic_targ = frozen_copy(self.actor), frozen_copy(self.critic)
        self.reset_optimizers()
        self.control_points = torch.as_tensor(geo.gripper_control_points(), dtype=torch.float32,
                                              device=device)
        self.expert_cfg = cfg.expert_config()
        self.n_updates = 0
        # model selection (select_episodes): the best validation-scored copy of the deployed
        # actor so far, its success rate and the online step it was taken at
        self.actor_deploy: GraspActor | None = None
        self.deploy_score, self.deploy_step = -1.0, -1

    def scale_lr(self, factor: float) -> None:
        """Step sizes := factor · (actor_lr, critic_lr) (the online schedule)."""
        for opt, lr in ((self.actor_opt, self.cfg.actor_lr), (self.critic_opt, self.cfg.critic_lr)):
            for group in opt.param_groups:
                group["lr"] = lr * factor

    def reset_optimizers(self) -> None:
        """Fresh Adam optimisers for actor and critic (no moments, step 0): a new agent's, and
        the online phase's with online_fresh_optimizer."""
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), self.cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), self.cfg.critic_lr)

    def goal_loss(self, goal_pred: torch.Tensor, b: GraspBatch) -> torch.Tensor:
        """L_AUX = L_POSE(ĝ, g) on the rows that have a goal label."""
        rot, t = goal_to_pose(goal_pred)
        return pose_loss(rot, t, b.goal[:, :3, :3], b.goal[:, :3, 3], self.control_points,
                         b.has_goal)

    def bc_loss(self, act: torch.Tensor, b: GraspBatch) -> torch.Tensor:
        """L_BC = L_POSE(Δ(μ_θ(s)), Δ(a*)) on the rows with an expert label."""
        rot, t = action_to_pose(act, self.max_t, self.max_r)
        rot_star, t_star = action_to_pose(b.expert_act, self.max_t, self.max_r)
        return pose_loss(rot, t, rot_star, t_star, self.control_points, b.has_expert)

    def critic_step(self, b: GraspBatch) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        with torch.no_grad():  # y is a fixed regression target
            mu_next = self.actor_targ(b.next_obs)
            eps = (cfg.target_noise * torch.randn_like(mu_next)).clamp(-cfg.noise_clip,
                                                                      cfg.noise_clip)
            a2 = (mu_next + eps).clamp(-1.0, 1.0)
            y = td_target(b.rew, b.terminated, self.critic_targ(b.next_obs, a2), cfg.gamma)
        q, goal_pred = self.critic.q_and_goal(b.obs, b.act)
        l_aux = self.goal_loss(goal_pred, b) if cfg.critic_aux else torch.zeros(())
        loss = critic_objective(q, y, l_aux)
        info = {"loss/q": loss.detach() - l_aux.detach(), "loss/critic_aux": l_aux.detach(),
                "debug/q1_mean": q[0].detach().mean(), "debug/y_mean": y.mean()}
        if cfg.conservative_alpha > 0.0:
            with torch.no_grad():  # ν(s) is a fixed distribution: no gradient into the actor
                mu = self.actor(b.obs)
                a_off = (mu + cfg.conservative_sigma * torch.randn_like(mu)).clamp(-1.0, 1.0)
            gap = conservative_penalty(self.critic(b.obs, a_off), q)
            loss = loss + cfg.conservative_alpha * gap
            info["loss/conservative_gap"] = gap.detach()
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        return info

    def actor_step(self, b: GraspBatch, lam: float) -> dict[str, torch.Tensor]:
        if self.cfg.wrist_turn_deg > 0.0:
            b = turn_about_wrist(b, np.deg2rad(self.cfg.wrist_turn_deg), self.cfg.wrist_turn_share,
                                 self.expert_cfg, self.max_t, self.max_r, self.control_points)
        act, goal_pred = self.actor.act_and_goal(b.obs)
        l_bc = self.bc_loss(act, b)
        l_aux = self.goal_loss(goal_pred, b) if self.cfg.actor_aux else torch.zeros(())
        q_pi = torch.zeros(())
        q_term = q_pi
        if lam > 0.0:
            # freeze φ so the actor step leaves the critic (and its grads) alone
            self.critic.requires_grad_(False)
            q_pi = self.critic(b.obs, act)[0]
            # TD3+BC's scale: the gradient of Q / mean|Q| does not grow with Q's magnitude
            q_term = q_pi / q_pi.detach().abs().mean().clamp_min(1e-3) if self.cfg.q_norm else q_pi
        loss = actor_objective(l_bc, q_term, l_aux, lam, self.cfg.actor_aux_weight)
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_opt.step()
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
        """a = μ(s) (+ N(0, noise²), clipped) for one observation, μ = `actor` (e.g.
        `candidate()`, `deployed()`), μ_θ by default."""
        actor = self.actor if actor is None else actor

        def act(obs: dict[str, np.ndarray]) -> np.ndarray:
            with torch.no_grad():
                a = actor(obs_to_tensors(obs, self.control_points.device))[0]
                if noise > 0.0:
                    a = (a + noise * torch.randn_like(a)).clamp(-1.0, 1.0)
            return a.cpu().numpy()
        return act

    def probe_policy(self, prob: float, candidates: int, sigma: float, gen: torch.Generator,
                     noise: float = 0.0, pick: Literal["critic", "random"] = "critic"
                     ) -> tuple[Policy, list[int]]:
        """The learner's online policy with probes (Config.probe_prob): at each step, with
        probability `prob`, one of `candidates` actions around μ_θ(s) (+ `noise`) instead of
        μ_θ(s) (+ `noise`): with pick "critic" the online critic φ's favourite (`critic_pick`,
        the critic whose gradient the actor follows), with "random" one drawn uniformly (the
        control). Probe decisions and candidates draw only from `gen`, in the same order for
        both picks. Also returns a one-element list counting the probes taken."""
        base, taken = self.policy(noise), [0]
        device = self.control_points.device

        def act(obs: dict[str, np.ndarray]) -> np.ndarray:
            a = base(obs)
            if prob <= 0.0 or float(torch.rand((), generator=gen)) >= prob:
                return a
            eps = sigma * torch.randn(candidates - 1, a.shape[-1], generator=gen)
            taken[0] += 1
            if pick == "random":
                k = int(torch.randint(candidates, (), generator=gen))  # 0: μ itself
                return a if k == 0 else np.clip(a + eps[k - 1].numpy(), -1.0, 1.0)
            with torch.no_grad():
                mu = torch.as_tensor(a, device=device)[None]
                picked = critic_pick(self.critic, obs_to_tensors(obs, device), mu, eps.to(device))
            return picked.cpu().numpy()
        return act, taken

    _MODULES = ("actor", "critic", "actor_targ", "critic_targ", "actor_opt", "critic_opt")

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

    def load_networks(self, state: dict[str, Any]) -> None:
        """Actor, critic and targets from an agent state; optimisers and counters stay fresh."""
        for k in ("actor", "critic", "actor_targ", "critic_targ"):
            getattr(self, k).load_state_dict(state[k])


# ---- the loop ----------------------------------------------------------------------------


def make_eval_env(cfg: Config, render_mode: str | None = None, **kwargs: Any) -> gym.Env:
    """The env on cfg.eval_split (held-out objects) unless `split` is passed explicitly."""
    kwargs.setdefault("split", cfg.eval_split)
    return make_env(cfg.env, render_mode=render_mode, **kwargs)


def _buffers(cfg: Config, seed: int) -> tuple[GraspReplay, GraspReplay]:
    n, gp = int(cfg.env_kwargs.get("num_points", 1024)), bool(
        cfg.env_kwargs.get("include_gripper_points", False))
    return (GraspReplay(cfg.expert_buffer_size, n, gp, seed=seed + 1),
            GraspReplay(cfg.online_buffer_size, n, gp, seed=seed + 2))


def train(cfg: Config, run: Run) -> dict[str, Any]:
    rng = seed_everything(cfg.seed)
    device = resolve_device(cfg.device)
    env = make_env(cfg.env, split=cfg.train_split, **cfg.env_kwargs)
    raw = env.unwrapped
    if not hasattr(raw, "ee_pose"):
        raise UserError(f"ga_ddpg needs tdrl/PandaGrasp-v0 (an expert), not {cfg.env}; use td3")
    expert = GraspExpert(env, cfg.expert_config())
    dart = DartNoise(cfg.dart_sigma, cfg.dart_push_prob)
    agent = GADDPG(cfg, raw.config.max_translation, raw.max_rotation, device)
    d_expert, d_online = _buffers(cfg, cfg.seed)
    sampler = MixedSampler(d_expert, d_online, cfg.online_fraction)
    counters = {"expert_episodes": 0, "expert_successes": 0, "pretrain_done": 0,
                "online_episodes": 0, "update_credit": 0.0}
    if cfg.init_checkpoint is not None and run.resume_state is None:
        init = checkpoint.load(Path(cfg.init_checkpoint), algo="ga_ddpg")
        try:
            agent.load_networks(init["state"]["agent"])
        except RuntimeError as e:  # shape mismatch: another point_widths / hidden widths
            raise UserError(f"init_checkpoint '{cfg.init_checkpoint}' has other network widths "
                            f"than this config; pass the same --point-widths/--actor-hidden") from e
    if run.resume_state is not None:
        s = run.resume_state
        agent.load_state_dict(s["agent"])
        counters |= s["counters"]
        if "d_expert" in s:
            d_expert.load_state_dict(s["d_expert"])
            d_online.load_state_dict(s["d_online"])
        set_rng_state(rng, s["rng"])
        torch.set_rng_state(s["torch_rng"])
    step = run.start_step

    def state() -> dict[str, Any]:
        out = {"agent": agent.state_dict(), "counters": dict(counters), "rng": rng_state(rng),
               "torch_rng": torch.get_rng_state()}
        if cfg.checkpoint_buffers:
            out |= {"d_expert": d_expert.state_dict(), "d_online": d_online.state_dict()}
        return out

    # phase 1: D_expert; a resume without buffers in its checkpoint (checkpoint_buffers=false)
    # reloads the run's own saved dataset instead of training on an empty D_expert
    saved = run.dir / "expert_dataset.pt"
    dataset = (Path(cfg.dataset) if cfg.dataset is not None
               else saved if run.resume_state is not None and saved.is_file() else None)
    if len(d_expert) == 0 and dataset is not None:
        d_expert.load_state_dict(load_expert_dataset(dataset, cfg.seed))
    elif len(d_expert) == 0 or counters["expert_episodes"] < cfg.expert_episodes:
        bar = Progress(cfg.expert_episodes, "expert data", initial=counters["expert_episodes"],
                       enabled=run.progress_enabled)
        while counters["expert_episodes"] < cfg.expert_episodes:
            i = counters["expert_episodes"]
            ep = rollout(env, expert, episode_seed(cfg.seed, i, 2), rng, None, dart, True, False)
            d_expert.add_episode(ep)
            counters["expert_episodes"] += 1
            counters["expert_successes"] += int(ep.success)
            bar.update(i + 1, success=counters["expert_successes"] / (i + 1))
        bar.close()
        torch.save(d_expert.state_dict(), run.dir / "expert_dataset.pt")
    # phase 2: pre-training on D_expert
    if counters["pretrain_done"] < cfg.pretrain_updates:
        bar = Progress(cfg.pretrain_updates, "pretrain", initial=counters["pretrain_done"],
                       enabled=run.progress_enabled)
        info: dict[str, torch.Tensor] = {}
        # the critic joins for the last pretrain_critic_updates (all of them if None)
        critic_from = (0 if cfg.pretrain_critic_updates is None
                       else max(0, cfg.pretrain_updates - cfg.pretrain_critic_updates))
        while counters["pretrain_done"] < cfg.pretrain_updates:
            info |= agent.update(d_expert.sample(cfg.batch_size), lam=cfg.pretrain_lam,
                                 critic=counters["pretrain_done"] >= critic_from)
            counters["pretrain_done"] += 1
            if counters["pretrain_done"] % 200 == 0:
                bar.update(counters["pretrain_done"], **info)
        bar.close()
        run.log(step, {f"pretrain/{k.split('/')[-1]}": v for k, v in info.items()})
        if cfg.online_fresh_optimizer:  # before the checkpoint, so a resume from it agrees
            agent.reset_optimizers()
        run.save_checkpoint(step, state())

    # phase 3: online episodes (or, offline, the same number of extra updates)
    progress = run.progress(cfg.total_steps)
    next_log = (step // cfg.log_every + 1) * cfg.log_every
    next_ckpt = (step // cfg.checkpoint_every + 1) * cfg.checkpoint_every if cfg.checkpoint_every else 0
    # no periodic evaluation without episodes to evaluate (eval_every from a preset, --eval-episodes 0)
    next_eval = ((step // cfg.eval_every + 1) * cfg.eval_every
                 if cfg.eval_every and cfg.eval_episodes else 0)
    stats: dict[str, list[float]] = {"train/episode_return": [], "train/episode_length": [],
                                     "train/learner_success": [], "train/expert_success": [],
                                     "train/probe_share": []}

    def next_round(after: int) -> int:
        """The first validation round (select_from + k · select_every) after step `after`."""
        if after < cfg.select_from:
            return cfg.select_from
        return cfg.select_from + ((after - cfg.select_from) // cfg.select_every + 1) * cfg.select_every

    # rounds due before a checkpoint ran before it was saved, so a resume goes on from the last
    next_select = next_round(counters.get("selected_at", -1))
    t0, step0 = time.perf_counter(), step
    info = {}
    while step < cfg.total_steps:
        if cfg.online:
            expert_drives = rng.random() < cfg.expert_drive_prob
            i = counters["online_episodes"]
            policy, probes = None, [0]
            if not expert_drives:
                # probe draws come from their own per-episode stream (3): the run's rng and
                # torch's global stream see the same numbers as without probes
                gen = torch.Generator().manual_seed(episode_seed(cfg.seed, i, 3))
                policy, probes = agent.probe_policy(cfg.probe_prob, cfg.probe_candidates,
                                                    cfg.probe_sigma, gen,
                                                    cfg.action_noise if cfg.use_rl else 0.0,
                                                    cfg.probe_pick)
            ep = rollout(env, expert, episode_seed(cfg.seed, i, 0), rng, policy, dart,
                         cfg.dagger, cfg.hindsight, cfg.dagger_label)
            d_online.add_episode(ep)
            counters["online_episodes"] += 1
            n_steps = len(ep)
            stats["train/episode_return"].append(sum(ep.rew))
            stats["train/episode_length"].append(n_steps)
            stats["train/expert_success" if expert_drives else "train/learner_success"].append(
                float(ep.success))
            if not expert_drives and cfg.probe_prob > 0.0:
                stats["train/probe_share"].append(probes[0] / n_steps)
        else:
            n_steps = min(25, cfg.total_steps - step)
        if cfg.online_lr_decay:  # from the step this episode began at, so resumes agree
            agent.scale_lr(max(0.0, 1.0 - step / cfg.total_steps))
        step += n_steps
        counters["update_credit"] += cfg.updates_per_step * n_steps
        while counters["update_credit"] >= 1.0:
            info |= agent.update(sampler.sample(cfg.batch_size))  # keep the last actor losses too
            counters["update_credit"] -= 1.0
        if step >= next_log:
            next_log += cfg.log_every
            metrics: dict[str, Any] = {k: float(np.mean(v)) for k, v in stats.items() if v}
            metrics["charts/sps"] = (step - step0) / (time.perf_counter() - t0)
            run.log(step, metrics | info)
            progress.update(step, **{k: v for k, v in metrics.items() if "success" in k})
            stats = {k: [] for k in stats}
        if next_eval and step >= next_eval:
            next_eval += cfg.eval_every
            run.log(step, _evaluate(cfg, agent, cfg.eval_episodes))
        if cfg.select_episodes and step >= next_select:
            next_select = next_round(step)
            run.log(step, _select(cfg, agent, step))
            counters["selected_at"] = step
        if next_ckpt and step >= next_ckpt:
            next_ckpt += cfg.checkpoint_every
            run.save_checkpoint(step, state())
    progress.close()
    env.close()
    if cfg.select_episodes and step >= cfg.select_from and counters.get("selected_at") != step:
        run.log(step, _select(cfg, agent, step))  # the final actor is a candidate too
        counters["selected_at"] = step
    run.save_checkpoint(step, state())
    summary: dict[str, Any] = {"steps": step, "updates": agent.n_updates}
    if counters["expert_episodes"]:  # none when D_expert was loaded from `dataset`
        summary["expert_success"] = counters["expert_successes"] / counters["expert_episodes"]
    if agent.actor_deploy is not None:
        summary |= {"deployed_step": agent.deploy_step, "deployed_select": agent.deploy_score}
    if cfg.eval_episodes:
        result = _evaluate(cfg, agent, cfg.eval_episodes, agent.deployed())
        run.log(step, result)
        summary |= result
    return summary


def _select(cfg: Config, agent: GADDPG, step: int) -> dict[str, float]:
    """One validation round of model selection: the candidate actor on select_split (the same
    episodes, evaluation seed 0, in every round and every run), kept if it scores best."""
    env = make_eval_env(cfg, split=cfg.select_split, **cfg.env_kwargs)
    result = evaluate_policy(env, agent.policy(actor=agent.candidate()), cfg.select_episodes,
                             seed=0)
    agent.keep_if_best(result["success_rate"], step)
    return {"select/success_rate": result["success_rate"],
            "select/best_success_rate": agent.deploy_score, "select/best_step": agent.deploy_step}


def _evaluate(cfg: Config, agent: GADDPG, episodes: int,
              actor: GraspActor | None = None) -> dict[str, float]:
    """eval_split success of `actor` (default: the current candidate, as periodic evaluation
    tracks learning)."""
    result = evaluate_policy(make_eval_env(cfg, **cfg.env_kwargs),
                             agent.policy(actor=actor or agent.candidate()), episodes,
                             seed=cfg.seed)
    return {"eval/return_mean": result["return_mean"], "eval/return_std": result["return_std"],
            "eval/success_rate": result["success_rate"],
            "eval/success_stderr": result["success_stderr"]}


def load_policy(payload: dict[str, Any], device: str = "cpu") -> Policy:
    """Deterministic μ_θ(s) (μ_θtarg(s) with act_with_target; the selected actor after model
    selection) for one observation dict."""
    cfg = payload["config"]
    actor = GraspActor(tuple(cfg["point_widths"]), tuple(cfg["actor_hidden"]))
    state = payload["state"]["agent"]
    # the validation-selected actor where model selection kept one, else the candidate
    weights = ("actor_deploy" if "actor_deploy" in state
               else "actor_targ" if cfg.get("act_with_target", False) else "actor")
    actor.load_state_dict(state[weights])
    actor.to(device).eval()

    def policy(obs: dict[str, np.ndarray]) -> np.ndarray:
        with torch.no_grad():
            return actor(obs_to_tensors(obs, device))[0].cpu().numpy()
    return policy


def export_policy(run_dir: str | Path, out_dir: str | Path,
                  checkpoint_file: str | Path | None = None) -> Path:
    """A small copy of a run (config.yaml, metrics.csv, its last checkpoint or
    `checkpoint_file`, without the buffers and optimiser states) that `tdrl eval` can still
    evaluate, e.g. for `pretrained/ga_ddpg`."""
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
