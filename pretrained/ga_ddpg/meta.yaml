tdrl_version: 0.1.0
torch: 2.13.0+cpu
numpy: 2.4.6
python: 3.11.7
platform: Linux-6.18.44-fc-v1782-x86_64-with-glibc2.36
command: /work/wt/gaddpg/src/tdrl/__main__.py train ga_ddpg --env tdrl/PandaGrasp-v0
  --dataset /tmp/gad2/bc1500/expert_dataset.pt --init-checkpoint /tmp/gad2/bc1500/checkpoints/step_0000003000.pt
  --pretrain-updates 2000 --total-steps 3000 --use-rl true --actor-aux false --critic-aux
  true --q-norm true --lam 0.02 --dagger-label approach --eval-episodes 0 --checkpoint-every
  1000 --log-every 500 --checkpoint-buffers false --quiet --run-dir /tmp/gad2/ga_qn002b
started: '2026-12-15 00:34:43'
