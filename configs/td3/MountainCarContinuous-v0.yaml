# TD3 on MountainCarContinuous-v0: rl-baselines3-zoo hyperparams/td3.yml (300k steps,
# exploration noise std 0.5, SB3 TD3 defaults otherwise). The zoo's noise is Ornstein–Uhlenbeck;
# tdrl follows the lecture's Gaussian noise, with the same σ = 0.5.
env: MountainCarContinuous-v0
total_steps: 300_000
gamma: 0.99
rho: 0.995
actor_lr: 1.0e-3
critic_lr: 1.0e-3
actor_hidden: [400, 300]
critic_hidden: [400, 300]
action_noise: 0.5
target_noise: 0.2
noise_clip: 0.5
policy_delay: 2
buffer_size: 1_000_000
batch_size: 256
learning_starts: 100
update_every: 1
utd_ratio: 1.0
eval_every: 10_000
eval_episodes: 10
checkpoint_every: 50_000
