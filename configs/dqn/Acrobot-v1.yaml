# rl-baselines3-zoo hyperparams/dqn.yml, Acrobot-v1 (n_timesteps 1e5, lr 6.3e-4, batch 128,
# buffer 5e4, learning_starts 0, train_freq 4, gradient_steps -1 (= 4 per round with one env),
# target_update_interval 250 env steps = 250 updates here, exploration 0.12 -> 0.1,
# net_arch [256, 256]). SB3 defaults: Huber loss, max_grad_norm 10, Adam.
env: Acrobot-v1
total_steps: 100_000
lr: 6.3e-4
batch_size: 128
buffer_size: 50_000
learning_starts: 0
gamma: 0.99
train_freq: 4
gradient_steps: 4
target_update_interval: 250
exploration_fraction: 0.12
eps_end: 0.1
hidden_sizes: [256, 256]
