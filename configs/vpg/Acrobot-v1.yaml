# Spinning Up VPG defaults (gamma 0.99, lam 0.97, vf_lr 1e-3) with the CartPole batch and step
# size of this repo (8 x 250 steps, pi_lr 3e-3); observation normalisation as the rl-baselines3-zoo
# on-policy Acrobot presets use (normalize: true). Not tuned further.
total_steps: 500_000
estimator: advantage
gamma: 0.99
gae_lambda: 0.97
num_envs: 8
n_steps: 250
hidden: [64, 64]
pi_lr: 0.003
vf_lr: 0.001
vf_iters: 40
normalize_obs: true
eval_every: 50_000
