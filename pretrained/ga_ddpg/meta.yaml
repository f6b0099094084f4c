tdrl_version: 0.1.0
torch: 2.13.0+cpu
numpy: 2.4.6
python: 3.11.7
platform: Linux-6.18.44-fc-v1782-x86_64-with-glibc2.36
command: .venv/bin/tdrl train ga_ddpg --env tdrl/PandaGrasp-v0 --dataset /tmp/gad/main_s0/expert_dataset.pt
  --pretrain-updates 2000 --total-steps 1000 --eval-episodes 0 --checkpoint-every
  500 --log-every 250 --checkpoint-buffers false --use-rl false --actor-aux false
  --critic-aux false --run-dir /tmp/gad/bc_dagger_small_s0
started: '2026-12-14 22:25:04'
