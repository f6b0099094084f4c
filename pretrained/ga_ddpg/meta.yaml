tdrl_version: 0.1.0
torch: 2.13.0+cpu
numpy: 2.4.6
python: 3.11.7
platform: Linux-6.18.44-fc-v1782-x86_64-with-glibc2.36
command: .venv/bin/tdrl train ga_ddpg --env tdrl/PandaGrasp-v0 --dataset /tmp/s8/runs/bc4500/expert_dataset.pt
  --gamma 1.0 --seed 0 --run-dir /tmp/s10/runs/g1_s0
started: '2026-12-15 14:16:00'
