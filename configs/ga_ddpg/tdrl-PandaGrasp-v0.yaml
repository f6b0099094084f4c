# GA-DDPG on tdrl/PandaGrasp-v0. Losses, expert-driven share 0.5, DART, DAgger and
# hindsight goals as Wang et al. 2021 (arXiv 2010.00824, Sec. 3 and App.); PointNet [32, 64, 128]
# on 256 points instead of PointNet++ on 1,024 (48× cheaper per update). Sizes are the recipe
# measured best on a 2-vCPU CPU (benchmarks/RESULTS_ga_ddpg.md), in one command: 4,500 DART
# expert episodes (≈ 80k transitions, ≈ 19 min), 7,000 BC updates, 2,000 critic warm-up
# updates on D_expert, then fresh optimisers and 12,000 noise-free online steps with one
# update each and validation rounds at 6k / 9k / 12k that pick the deployed actor (≈ 20 min):
# 35 min from nothing on an AMX Xeon. Measured (200 held-out test episodes, seeds 0/1/2):
# 92.5 / 93.0 / 91.0% (mean 92.2%), level with
# BC + DAgger in the same protocol (92.8%, and 92.5% with pre-training's optimiser states), not
# above it: the critic does not rank actions well enough for −λQ to help.
env: tdrl/PandaGrasp-v0
env_kwargs: {num_points: 256, include_gripper_points: true}
# 4,500 expert episodes (≈ 19 min of the run): 3× the data is what teaches BC the wrist turn
# best; 1,500 scored 2–3 points lower in every row
expert_episodes: 4_500
# the expert's goal set from the straight-down approach only: the learner cannot tell which of
# the 17 tilted approaches the expert chose (held-out BC correlation of the
# tilt components ≤ 0.1 with them, ≈ 0.4 without); with them the preset scored 84.0 / 77.5%
expert_tilts_deg: [0.0]
dart_sigma: 0.1
dart_push_prob: 0.05
# BC (7,000 actor steps) first, then the critic joins for the last 2,000 (TD + aux on D_expert)
pretrain_updates: 9_000
pretrain_critic_updates: 2_000
pretrain_lam: 0.0
total_steps: 12_000
expert_drive_prob: 0.5
online_fraction: 0.5
# λ = 0.2 on raw Q collapsed the policy (1%); Q-normalised, λ = 0.005 scores 92.5 / 93.0 /
# 91.0% against 0.02's 90.5 / 91.5 / 92.0% and λ = 0 (BC + DAgger) 91.0 / 94.5 / 93.0%: the
# less −λQ, the better
lam: 0.005
q_norm: true
# the expert's own label off its approach corridor is "back to the pre-grasp": as DAgger labels
# it collapsed BC + DAgger to 2.5%, the goal-directed label gave 86.5%
dagger_label: approach
# no goal head on the actor (the paper has one): it shares the actor's encoder with L_BC,
# and its loss (≈ 0.02–0.03 m) is about twice L_BC's (≈ 0.012 m); with it the preset and
# BC + DAgger both score lower (89.3% and 87.3% against 90.5% and 92.5%)
actor_aux: false
# no exploration noise on the learner's actions: its episodes are DAgger-labelled anyway, and
# with noise 0.1 the online phase stopped improving after 3k steps
action_noise: 0.0
critic_aux: true
# γ = 1 (the paper: 0.95): the only reward is the 0/1 grasp outcome at the end and the
# horizon is observed (time_left), so Q(s, a) = P(success | s, a) and the critic no longer
# prefers whatever ends the episode sooner; 90.0 / 90.5 / 91.0% against 90.5 / 90.0 / 86.0%
# at γ = 0.95
gamma: 1.0
rho: 0.995
# both Adam optimisers start afresh when pre-training ends (the paper's online phase does not
# say; BC + DAgger from a checkpoint starts so too): 90.5 / 91.5 / 92.0% against 90.0 / 90.5 /
# 91.0% carrying pre-training's states over
online_fresh_optimizer: true
actor_lr: 3.0e-4
critic_lr: 3.0e-4
point_widths: [32, 64, 128]
batch_size: 64
updates_per_step: 1.0
# one actor step per critic step: with λ = 0.02 the actor's step is nearly all BC, and TD3's
# delay of 2 halved the BC steps of the online phase
policy_delay: 1
# deploy the Polyak-averaged actor μ_θtarg: +3 points over μ_θ for this preset's last
# online updates
act_with_target: true
# model selection: at 6k, 9k and 12k online steps the deployed actor plays 200 validation
# episodes on the training objects (never the held-out test objects) and the best one is
# deployed. Held-out success swings by 2–5 points between checkpoints 1k steps apart, and
# validation does not track the swings (within-run correlation −0.06):
# unbiased, ≈ 2.5 min, not a measured gain
select_episodes: 200
select_split: train
select_every: 3_000
select_from: 6_000
eval_episodes: 200
eval_every: 0
checkpoint_every: 1_000
log_every: 500
