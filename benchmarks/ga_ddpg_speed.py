"""GA-DDPG update cost: ms per BC update and per RL update (critic + every 2nd actor step).

Compares tdrl's PointNet encoder (last layer and max-pool as one autograd node,
`tdrl.pointnet.LinearMaxPool`) with the textbook form (every layer on every point, then
`max`), interleaved in one process (CPU time, one thread), on batches of real observations
from a few DART expert episodes:

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ga_ddpg_speed.py
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ga_ddpg_speed.py --point-widths 64 128 256 \
        --hidden 256 256
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from tdrl import pointnet
from tdrl.algos import ga_ddpg
from tdrl.envs import make_env
from tdrl.envs.grasp.expert import DartNoise, GraspExpert
from tdrl.grasp_data import rollout
from tdrl.replay.grasp import GraspReplay
from tdrl.utils import flush_denormals


def textbook_forward(self: pointnet.PointNetEncoder, feats: torch.Tensor) -> torch.Tensor:
    """max_n MLP(p_n), as autograd sees it without the fused node."""
    return self.point_mlp(feats).max(dim=1).values


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--point-widths", type=int, nargs="+", default=[32, 64, 128])
    p.add_argument("--hidden", type=int, nargs="+", default=[256])
    p.add_argument("--episodes", type=int, default=8, help="expert episodes to draw batches from")
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--updates", type=int, default=10, help="updates per round and variant")
    ns = p.parse_args()
    torch.set_num_threads(1)
    env_kwargs = {"num_points": 256, "include_gripper_points": True}
    cfg = ga_ddpg.Config(env_kwargs=env_kwargs, point_widths=tuple(ns.point_widths),
                         actor_hidden=tuple(ns.hidden), critic_hidden=tuple(ns.hidden))
    env = make_env("tdrl/PandaGrasp-v0", split="train", **env_kwargs)
    expert, rng = GraspExpert(env), np.random.default_rng(0)
    data = GraspReplay(10_000, env_kwargs["num_points"], gripper_points=True, seed=0)
    for i in range(ns.episodes):
        data.add_episode(rollout(env, expert, i, rng, None, DartNoise(0.1, 0.05), True, False))
    env.close()
    raw = env.unwrapped
    fused = pointnet.PointNetEncoder.forward
    variants = {"fused": fused, "textbook": textbook_forward}
    agents = {name: ga_ddpg.GADDPG(dataclasses.replace(cfg, use_rl=True),
                                   raw.config.max_translation, raw.max_rotation)
              for name in variants}
    spent = {(name, kind): 0.0 for name in variants for kind in ("bc", "rl")}
    with flush_denormals():
        for _ in range(ns.rounds):
            for name, forward in variants.items():
                pointnet.PointNetEncoder.forward = forward  # type: ignore[method-assign]
                agent = agents[name]
                agent.update(data.sample(cfg.batch_size), lam=0.0, critic=False)  # warm-up
                t0 = time.process_time()
                for _ in range(ns.updates):
                    agent.update(data.sample(cfg.batch_size), lam=0.0, critic=False)
                spent[name, "bc"] += time.process_time() - t0
                t0 = time.process_time()
                for _ in range(ns.updates):
                    agent.update(data.sample(cfg.batch_size))
                spent[name, "rl"] += time.process_time() - t0
    pointnet.PointNetEncoder.forward = fused  # type: ignore[method-assign]
    n = ns.rounds * ns.updates
    print(f"PointNet {ns.point_widths}, heads {ns.hidden}, batch {cfg.batch_size}, "
          f"{env_kwargs['num_points']} points + 6 gripper points, ms per update (CPU time):")
    for kind in ("bc", "rl"):
        f, t = spent["fused", kind] / n * 1e3, spent["textbook", kind] / n * 1e3
        print(f"  {kind}: fused {f:.1f}, textbook {t:.1f} ({t / f:.2f}x)")


if __name__ == "__main__":
    main()
