# TD3 on Pendulum-v1: rl-baselines3-zoo hyperparams/td3.yml (γ = 0.98, buffer 200k, normal
# noise σ = 0.1, lr 1e-3, net_arch [400, 300]; smoothing 0.2 clipped at 0.5 and policy delay 2
# as in Fujimoto et al.), except the update schedule: the zoo's 10k uniform-random warm-up
# steps with one update per collected step at each episode's end reach ≈ −175 only by 20k
# steps; learning from step 1,000 with one update after every env step (SB3's own defaults:
# learning_starts 100, train_freq 1) reaches ≈ −150 within 15k (benchmarks/RESULTS_offpolicy.md).
env: Pendulum-v1
total_steps: 15_000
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
learning_starts: 1_000
update_every: 1
utd_ratio: 1.0
eval_every: 2_500
eval_episodes: 10
checkpoint_every: 10_000
