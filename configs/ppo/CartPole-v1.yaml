# rl-baselines3-zoo hyperparams/ppo.yml, CartPole-v1 (tuned): lin_0.001 -> lr + anneal_lr,
# lin_0.2 -> clip_range + anneal_clip; SB3 defaults elsewhere (64x64 tanh, vf_coef 0.5, grad 0.5).
total_steps: 100_000
num_envs: 8
n_steps: 32
batch_size: 256
gae_lambda: 0.8
gamma: 0.98
n_epochs: 20
ent_coef: 0.0
lr: 0.001
anneal_lr: true
clip_range: 0.2
anneal_clip: true
eval_every: 10_000
log_every: 2_048
