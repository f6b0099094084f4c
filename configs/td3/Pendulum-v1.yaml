# TD3 on Pendulum-v1: rl-baselines3-zoo hyperparams/td3.yml (Pendulum: 20k steps, γ = 0.98,
# buffer 200k, learning_starts 10k, normal noise σ = 0.1, lr 1e-3, net_arch [400, 300],
# train_freq [1, "episode"] with gradient_steps -1, i.e. one update per collected step, run at
# the end of each 200-step episode: update_every 200, utd_ratio 1). Smoothing and delay as TD3.
env: Pendulum-v1
total_steps: 20_000
gamma: 0.98
rho: 0.995
actor_lr: 1.0e-3
critic_lr: 1.0e-3
actor_hidden: [400, 300]
critic_hidden: [400, 300]
action_noise: 0.1
target_noise: 0.2
noise_clip: 0.5
policy_delay: 2
buffer_size: 200_000
batch_size: 256
learning_starts: 10_000
update_every: 200
utd_ratio: 1.0
eval_every: 5_000
eval_episodes: 10
checkpoint_every: 10_000
