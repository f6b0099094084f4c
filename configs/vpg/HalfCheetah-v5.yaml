# Spinning Up MuJoCo benchmark setting for VPG (spinningup.openai.com/en/latest/spinningup/bench.html):
# (64, 32) tanh networks, 4000 steps per update, 3M steps, pi_lr 3e-4, vf_lr 1e-3,
# train_v_iters 80, gamma 0.99, lam 0.97. Not run here (CPU budget).
total_steps: 3_000_000
estimator: advantage
gamma: 0.99
gae_lambda: 0.97
num_envs: 4
n_steps: 1000
hidden: [64, 32]
pi_lr: 0.0003
vf_lr: 0.001
vf_iters: 80
normalize_advantage: true
eval_every: 100_000
checkpoint_every: 500_000
