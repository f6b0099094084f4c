# rl-baselines3-zoo hyperparams/ppo.yml, Acrobot-v1: normalize (obs + reward), 16 envs x 256 steps,
# gae_lambda 0.94, gamma 0.99, 4 epochs, ent_coef 0; SB3 defaults elsewhere (batch 64, lr 3e-4).
total_steps: 1_000_000
num_envs: 16
n_steps: 256
batch_size: 64
gae_lambda: 0.94
gamma: 0.99
n_epochs: 4
ent_coef: 0.0
normalize_obs: true
normalize_reward: true
eval_every: 50_000
log_every: 4_096
