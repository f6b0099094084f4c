# rl-baselines3-zoo hyperparams/ppo.yml, Hopper-v3 (tuned; same model as v5): normalize,
# 1 env x 512 steps, batch 32, gamma 0.999, lr 9.80828e-5, ent_coef 2.29519e-3, clip 0.2,
# 5 epochs, gae_lambda 0.99, max_grad_norm 0.7, vf_coef 0.835671,
# policy_kwargs log_std_init -2, ortho_init False, ReLU, pi/vf [256, 256].
total_steps: 1_000_000
num_envs: 1
n_steps: 512
batch_size: 32
gamma: 0.999
lr: 9.80828e-05
ent_coef: 0.00229519
clip_range: 0.2
n_epochs: 5
gae_lambda: 0.99
max_grad_norm: 0.7
vf_coef: 0.835671
log_std_init: -2.0
ortho_init: false
activation: relu
hidden: [256, 256]
normalize_obs: true
normalize_reward: true
eval_every: 50_000
log_every: 4_096
