# rl-baselines3-zoo hyperparams/dqn.yml, MountainCar-v0 (n_timesteps 1.2e5, lr 4e-3, batch 128,
# buffer 1e4, learning_starts 1000, gamma 0.98, train_freq 16, gradient_steps 8,
# target_update_interval 600 env steps = 300 updates here (8 per 16 steps), exploration
# 0.2 -> 0.07, net_arch [256, 256]). SB3 defaults: Huber loss, max_grad_norm 10, Adam.
env: MountainCar-v0
total_steps: 120_000
lr: 4.0e-3
batch_size: 128
buffer_size: 10_000
learning_starts: 1_000
gamma: 0.98
train_freq: 16
gradient_steps: 8
target_update_interval: 300
exploration_fraction: 0.2
eps_end: 0.07
hidden_sizes: [256, 256]
