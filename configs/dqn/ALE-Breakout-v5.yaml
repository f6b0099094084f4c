# rl-baselines3-zoo hyperparams/dqn.yml, "atari" block (used for BreakoutNoFrameskip-v4): 1e7 steps,
# buffer 1e5, lr 1e-4, batch 32, learning_starts 1e5, train_freq 4, gradient_steps 1,
# target_update_interval 1000 env steps = 250 updates here, exploration 0.1 -> 0.01, Adam,
# Huber, max_grad_norm 10. Pipeline as Mnih et al. 2015 / the zoo's AtariWrapper (no-op starts
# 30, frame skip 4 with max-pool, 84×84 grey, 4 frames, episodic life, reward clipping), and
# repeat_action_probability 0 as in NoFrameskip-v4. Network: the exact 2013 DQN (Mnih et al.
# 2013), the lecture's network; --network nature2015 gives the zoo's/Nature's CNN.
env: ALE/Breakout-v5
total_steps: 10_000_000
network: dqn2013
lr: 1.0e-4
batch_size: 32
buffer_size: 100_000
learning_starts: 100_000
gamma: 0.99
train_freq: 4
gradient_steps: 1
target_update_interval: 250
exploration_fraction: 0.1
eps_end: 0.01
loss: huber
max_grad_norm: 10.0
eval_every: 250_000
eval_episodes: 5
checkpoint_every: 500_000
save_buffer: false
