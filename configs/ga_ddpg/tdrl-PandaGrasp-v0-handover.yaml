# GA-DDPG fine-tuned for moving objects: pretrained/ga_ddpg (trained on resting objects) goes on
# learning on episodes where a hand carries the object (motion=handover, 60% of the episodes;
# the rest rest on the table), labelled by the closed-loop expert, which replans from the
# object's current pose every step. Its observation keeps only the latest camera frame
# (cloud_memory: 1), so a moving object leaves no trail of points where it was.
#   tdrl grasp collect --episodes 300 --split train --seed 20000 --noise 0.1 --num-points 256 \
#     --gripper-points --env-kwargs motion=handover,cloud_memory=1 --tilts-deg 0 --out d.npz
#   tdrl train ga_ddpg --config configs/ga_ddpg/tdrl-PandaGrasp-v0-handover.yaml --dataset d.npz
# Measured: docs/grasping.md (moving objects) and benchmarks/results/grasp/ga_ddpg_handover_ft*.
env: tdrl/PandaGrasp-v0
env_kwargs: {num_points: 256, include_gripper_points: true, cloud_memory: 1}
# the training env only: tdrl eval of the run sees env_kwargs (resting objects by default)
train_env_kwargs: {motion: handover, motion_prob: 0.6}
init_checkpoint: pretrained/ga_ddpg/checkpoints/step_0000012016.pt
# D_expert: 300 handover episodes of the expert (or --dataset, one file for every seed)
expert_episodes: 300
expert_tilts_deg: [0.0]
dart_sigma: 0.1
dart_push_prob: 0.05
# the actor and critic are trained already: straight to online episodes
pretrain_updates: 0
total_steps: 8_000
expert_drive_prob: 0.5
online_fraction: 0.5
lam: 0.005
q_norm: true
dagger_label: approach
actor_aux: false
action_noise: 0.0
critic_aux: true
gamma: 1.0
rho: 0.995
actor_lr: 3.0e-4
critic_lr: 3.0e-4
point_widths: [32, 64, 128]
batch_size: 64
updates_per_step: 1.0
policy_delay: 1
act_with_target: true
select_episodes: 0
eval_episodes: 0
eval_every: 0
checkpoint_every: 2_000
checkpoint_buffers: false
log_every: 500
