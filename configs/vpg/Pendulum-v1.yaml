# Spinning Up VPG defaults (4000 steps per update, gamma 0.99, lam 0.97, vf_lr 1e-3,
# train_v_iters 80) with gamma 0.9 from the rl-baselines3-zoo Pendulum-v1 presets (short horizon)
# and pi_lr 1e-3. VPG is weak on Pendulum; expect slow progress. Not tuned further.
total_steps: 1_000_000
estimator: advantage
gamma: 0.9
gae_lambda: 0.97
num_envs: 4
n_steps: 1000
hidden: [64, 64]
pi_lr: 0.001
vf_lr: 0.001
vf_iters: 80
normalize_obs: true
eval_every: 100_000
