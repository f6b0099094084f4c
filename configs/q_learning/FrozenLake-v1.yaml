# Slippery FrozenLake 4x4: stochastic transitions need a decaying step size (Robbins–Monro,
# α_n = 1/n^ω with 0.5 < ω ≤ 1; Even-Dar & Mansour 2003 recommend ω ≈ 0.8) and long exploration.
env: FrozenLake-v1
gamma: 0.99
total_steps: 300000
lr: 1.0
lr_schedule: visits
lr_power: 0.8
eps_start: 1.0
eps_end: 0.1
exploration_fraction: 0.8
eval_episodes: 1000
log_every: 5000
checkpoint_every: 50000
