# TD3 on Walker2d-v5: Fujimoto, van Hoof & Meger 2018 (arXiv:1802.09477) and the authors' reference
# settings (github.com/sfujim/TD3): 2x256 ReLU, Adam 3e-4, batch 256, τ = 0.005 (ρ = 0.995),
# γ = 0.99, exploration N(0, 0.1), smoothing N(0, 0.2) clipped at 0.5, policy_delay 2,
# 25_000 uniform random start steps, 1e6 steps.
env: Walker2d-v5
total_steps: 1_000_000
gamma: 0.99
rho: 0.995
actor_lr: 3.0e-4
critic_lr: 3.0e-4
actor_hidden: [256, 256]
critic_hidden: [256, 256]
action_noise: 0.1
target_noise: 0.2
noise_clip: 0.5
policy_delay: 2
buffer_size: 1_000_000
batch_size: 256
learning_starts: 25_000
update_every: 1
utd_ratio: 1.0
eval_every: 10_000
eval_episodes: 10
checkpoint_every: 100_000
