# SAC on MountainCarContinuous-v0: rl-baselines3-zoo hyperparams/sac.yml ("Tuned": 50k steps,
# lr 3e-4, buffer 50k, batch 512, fixed ent_coef 0.1, train_freq 32 / gradient_steps 32,
# γ = 0.9999, τ = 0.01, learning_starts 0, net_arch [64, 64]). The zoo also uses gSDE
# exploration, which tdrl does not have, so this preset explores with plain SAC noise and the
# sparse goal may take several seeds (or more steps) to find.
env: MountainCarContinuous-v0
total_steps: 50_000
gamma: 0.9999
rho: 0.99
actor_lr: 3.0e-4
critic_lr: 3.0e-4
actor_hidden: [64, 64]
critic_hidden: [64, 64]
autotune_alpha: false
alpha: 0.1
buffer_size: 50_000
batch_size: 512
learning_starts: 0
update_every: 32
utd_ratio: 1.0
eval_every: 5_000
eval_episodes: 10
checkpoint_every: 10_000
