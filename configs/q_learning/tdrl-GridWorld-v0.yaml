# The lecture's 12x7 grid world. Deterministic moves, so α = 1 copies the Bellman target exactly
# (asynchronous Q-iteration); random starts make every cell visited often.
env: tdrl/GridWorld-v0
env_kwargs:
  random_start: true
gamma: 0.9
total_steps: 30000
lr: 1.0
lr_schedule: constant
eps_start: 1.0
eps_end: 0.1
exploration_fraction: 0.5
eval_episodes: 10
log_every: 500
checkpoint_every: 10000
