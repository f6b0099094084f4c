# DDPG on Walker2d-v5: rl-baselines3-zoo hyperparams/ddpg.yml, tuned on the PyBullet counterparts
# (HalfCheetahBulletEnv-v0 "pybullet-defaults": γ = 0.98, buffer 200k, learning_starts 10k,
# normal noise σ = 0.1, train_freq 1 / gradient_steps 1, lr 1e-3, net_arch [400, 300],
# SB3 batch 256, τ = 0.005); the zoo has no MuJoCo DDPG entry. Lillicrap et al. 2016 used
# 400-300 nets as well, with OU noise, τ = 0.001 and batch 64.
env: Walker2d-v5
total_steps: 1_000_000
gamma: 0.98
rho: 0.995
actor_lr: 1.0e-3
critic_lr: 1.0e-3
actor_hidden: [400, 300]
critic_hidden: [400, 300]
action_noise: 0.1
buffer_size: 200_000
batch_size: 256
learning_starts: 10_000
update_every: 1
utd_ratio: 1.0
eval_every: 10_000
eval_episodes: 10
checkpoint_every: 100_000
