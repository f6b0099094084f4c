# rl-baselines3-zoo hyperparams/ppo.yml, HalfCheetah-v3 (tuned; same model as v5): normalize,
# 1 env x 512 steps, batch 64, gamma 0.98, lr 2.0633e-5, ent_coef 4.01762e-4, clip 0.1,
# 20 epochs, gae_lambda 0.92, max_grad_norm 0.8, vf_coef 0.58096,
# policy_kwargs log_std_init -2, ortho_init False, ReLU, pi/vf [256, 256].
total_steps: 1_000_000
num_envs: 1
n_steps: 512
batch_size: 64
gamma: 0.98
lr: 2.0633e-05
ent_coef: 0.000401762
clip_range: 0.1
n_epochs: 20
gae_lambda: 0.92
max_grad_norm: 0.8
vf_coef: 0.58096
log_std_init: -2.0
ortho_init: false
activation: relu
hidden: [256, 256]
normalize_obs: true
normalize_reward: true
eval_every: 50_000
log_every: 4_096
