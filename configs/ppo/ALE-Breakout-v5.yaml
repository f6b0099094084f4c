# CleanRL ppo_atari.py (Huang et al. 2022, "The 37 Implementation Details of PPO"), the zoo's
# ppo.yml "atari" block alike: 8 envs × 128 steps, 4 epochs of 4 minibatches (256), lr 2.5e-4
# annealed to 0, clip 0.1 (value clip 0.1), entropy 0.01, GAE λ 0.95, γ 0.99, grad norm 0.5.
# Pipeline as the DQN papers (no-op starts, frame skip 4, 84×84 grey, 4 frames, a lost life
# terminal, rewards clipped to their sign); policy and value each a Nature CNN.
env: ALE/Breakout-v5
total_steps: 10_000_000
num_envs: 8
n_steps: 128
batch_size: 256
n_epochs: 4
lr: 0.00025
anneal_lr: true
gamma: 0.99
gae_lambda: 0.95
clip_range: 0.1
clip_range_vf: 0.1
ent_coef: 0.01
vf_coef: 0.5
max_grad_norm: 0.5
eval_every: 500_000
eval_episodes: 5
