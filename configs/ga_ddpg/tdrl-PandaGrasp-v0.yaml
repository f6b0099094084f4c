# GA-DDPG on tdrl/PandaGrasp-v0. Losses, γ = 0.95, expert-driven share 0.5, DART,
# DAgger and hindsight goals as Wang et al. 2021 (arXiv 2010.00824, Sec. 3 and App.). Sizes are
# the CPU budget of /work/shared/GRASPING.md ("A budget that fits"): ≈ 3k expert episodes
# (≈ 45k transitions), 20k BC pre-training updates, then 15k online steps with one update each;
# PointNet [32, 64, 128] on 256 points instead of PointNet++ on 1,024 (48× cheaper per update).
env: tdrl/PandaGrasp-v0
env_kwargs: {num_points: 256, include_gripper_points: true}
expert_episodes: 3_000
dart_sigma: 0.1
dart_push_prob: 0.05
pretrain_updates: 20_000
pretrain_lam: 0.0
total_steps: 15_000
expert_drive_prob: 0.5
online_fraction: 0.5
# λ = 0.2 on raw Q collapsed the policy (RESULTS session 1: 1%); Q-normalised λ = 0.02 gave the
# best held-out success measured (RESULTS session 2: 88.5% after 3k online steps, one seed)
lam: 0.02
q_norm: true
# the expert's own label off its approach corridor is "back to the pre-grasp": as DAgger labels
# it collapsed BC + DAgger to 2.5%, the goal-directed label gave 86.5% (RESULTS session 2)
dagger_label: approach
gamma: 0.95
rho: 0.995
actor_lr: 3.0e-4
critic_lr: 3.0e-4
point_widths: [32, 64, 128]
batch_size: 64
updates_per_step: 1.0
eval_episodes: 200
eval_every: 5_000
checkpoint_every: 5_000
