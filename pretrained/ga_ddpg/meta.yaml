tdrl_version: 0.1.0
torch: 2.13.0+cpu
numpy: 2.4.6
python: 3.11.7
platform: Linux-6.18.44-fc-v2633-x86_64-with-glibc2.36
command: .venv/bin/tdrl train ga_ddpg --env tdrl/PandaGrasp-v0 --seed 0 --dataset
  /tmp/s12/runs/u2d2_s0/expert_dataset.pt --run-dir /tmp/s14/runs/lam005_s0 --quiet
  --lam 0.005
started: '2026-12-15 21:30:18'
