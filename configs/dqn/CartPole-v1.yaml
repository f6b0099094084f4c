# rl-baselines3-zoo hyperparams/dqn.yml, CartPole-v1 (n_timesteps 5e4, lr 2.3e-3, batch 64,
# buffer 1e5, learning_starts 1000, train_freq 256, gradient_steps 128, exploration 0.16 -> 0.04,
# net_arch [256, 256]). The zoo's target_update_interval: 10 counts *env* steps in SB3 and only
# fires between training rounds, i.e. φ⁻ ← φ once before each round of 128 updates: here C = 128
# updates. SB3 defaults: Huber loss, max_grad_norm 10, Adam.
# One deviation from the zoo: double: true (van Hasselt et al. 2016). With the zoo's values the
# greedy return swings between ~100 and 500 late in training, and the best of the evaluations
# every 5k steps reached 500 on only 2 of seeds 0-2 (6 of 8 on seeds 0-7). Double DQN reached
# 500 on 6 of 6 (seeds 0-5); the final evaluation still oscillates (500 on 3 of 6), which is why
# checkpoints/best.pt keeps the best evaluated policy (benchmarks/RESULTS_dqn.md).
env: CartPole-v1
total_steps: 50_000
lr: 2.3e-3
batch_size: 64
buffer_size: 100_000
learning_starts: 1_000
gamma: 0.99
train_freq: 256
gradient_steps: 128
target_update_interval: 128
exploration_fraction: 0.16
eps_end: 0.04
hidden_sizes: [256, 256]
loss: huber
max_grad_norm: 10.0
double: true
eval_every: 5_000
