# rl-baselines3-zoo hyperparams/ppo.yml, Pendulum-v1 (tuned) WITHOUT its gSDE exploration
# (use_sde, sde_sample_freq 4), which tdrl does not implement: 4 envs x 1024 steps, gae_lambda 0.95,
# gamma 0.9, 10 epochs, lr 1e-3, clip 0.2, ent_coef 0; SB3 defaults elsewhere (batch 64).
total_steps: 100_000
num_envs: 4
n_steps: 1024
batch_size: 64
gae_lambda: 0.95
gamma: 0.9
n_epochs: 10
ent_coef: 0.0
lr: 0.001
clip_range: 0.2
eval_every: 20_000
log_every: 4_096
