# DDPG on MountainCarContinuous-v0: rl-baselines3-zoo hyperparams/ddpg.yml ("Tuned": 300k steps,
# noise std 0.5, SB3 DDPG defaults otherwise: lr 1e-3, batch 256, τ = 0.005, γ = 0.99,
# learning_starts 100, net_arch [400, 300]). The zoo's noise is Ornstein–Uhlenbeck; tdrl follows
# the lecture's Gaussian noise with the same σ.
env: MountainCarContinuous-v0
total_steps: 300_000
gamma: 0.99
rho: 0.995
actor_lr: 1.0e-3
critic_lr: 1.0e-3
actor_hidden: [400, 300]
critic_hidden: [400, 300]
action_noise: 0.5
buffer_size: 1_000_000
batch_size: 256
learning_starts: 100
update_every: 1
utd_ratio: 1.0
eval_every: 10_000
eval_episodes: 10
checkpoint_every: 50_000
