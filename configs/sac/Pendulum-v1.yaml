# SAC on Pendulum-v1: rl-baselines3-zoo hyperparams/sac.yml (n_timesteps 20000, learning_rate 1e-3,
# otherwise SB3 defaults: 2x256, batch 256, buffer 1e6, τ = 0.005, γ = 0.99, ent_coef auto
# (initial α = 1), learning_starts 100, one gradient step per env step).
env: Pendulum-v1
total_steps: 20_000
gamma: 0.99
rho: 0.995
actor_lr: 1.0e-3
critic_lr: 1.0e-3
alpha_lr: 1.0e-3
actor_hidden: [256, 256]
critic_hidden: [256, 256]
autotune_alpha: true
alpha: 1.0
buffer_size: 1_000_000
batch_size: 256
learning_starts: 100
update_every: 1
utd_ratio: 1.0
eval_every: 5_000
eval_episodes: 10
checkpoint_every: 10_000
