# Spinning Up VPG (Achiam 2018, spinup/algos/pytorch/vpg/vpg.py defaults: gamma 0.99, lam 0.97,
# vf_lr 1e-3, Adam, one policy step per batch) with a smaller batch (8 x 250 = 2000 steps) and
# pi_lr 3e-3 chosen here so 200k steps suffice (measured: docs/vpg.md); (64, 64) tanh.
total_steps: 200_000
estimator: advantage
gamma: 0.99
gae_lambda: 0.97
normalize_advantage: true
num_envs: 8
n_steps: 250
hidden: [64, 64]
pi_lr: 0.003
vf_lr: 0.001
vf_iters: 40
eval_every: 20_000
