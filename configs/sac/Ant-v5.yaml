# SAC on Ant-v5: Haarnoja et al. 2018b, "Soft Actor-Critic Algorithms and Applications" (arXiv:1812.05905),
# Table 1: Adam 3e-4, 2x256 ReLU, batch 256, buffer 1e6, τ = 0.005 (ρ = 0.995), γ = 0.99,
# one gradient step per env step, automatic α toward H̄ = −|A|. learning_starts 10_000 and the
# step budget follow rl-baselines3-zoo hyperparams/sac.yml (MuJoCo defaults; Humanoid 2e6).
env: Ant-v5
total_steps: 1_000_000
gamma: 0.99
rho: 0.995
actor_lr: 3.0e-4
critic_lr: 3.0e-4
alpha_lr: 3.0e-4
actor_hidden: [256, 256]
critic_hidden: [256, 256]
autotune_alpha: true
alpha: 1.0
buffer_size: 1_000_000
batch_size: 256
learning_starts: 10_000
update_every: 1
utd_ratio: 1.0
eval_every: 10_000
eval_episodes: 10
checkpoint_every: 100_000
