tdrl_version: 0.1.0
torch: 2.13.0+cpu
numpy: 2.4.6
python: 3.11.7
platform: Linux-6.18.44-fc-v3296-x86_64-with-glibc2.36
command: /work/main/.venv/bin/tdrl train ga_ddpg --config configs/ga_ddpg/tdrl-PandaGrasp-v0-handover.yaml
  --seed 0 --dataset /tmp/grasp29/handover_mem1_train300.npz --run-dir /tmp/grasp29/runs/ft_s0
  --quiet
started: '2026-12-18 18:40:41'
