"""What behaviour cloning learns of each action component, on expert states it never trained on.

Trains GA-DDPG's actor by BC alone (L_POSE, the preset's sizes) on the first 90% of an expert
dataset's episodes and, every --eval-every updates, compares μ_θ(s) with the expert's labels a*
on the held-out 10%: the correlation of each component (translation x, y, z, rotation-vector
x, y, z), the mean |rotation| predicted and labelled, and, on the top-down states whose goal
needs 15–75° of wrist rotation (far from the ±90° where the twin grasp takes over), how often
the predicted wrist rotation has the label's sign (0.5 = a coin). As references it prints how
the labels' wrist rotation correlates with the goal's yaw, and how often turning onto the
observed cloud's minor principal axis has the label's sign.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ga_ddpg_bc_fit.py RUN/expert_dataset.pt
    # more data: several runs' datasets (different seeds, different episodes), joined
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ga_ddpg_bc_fit.py RUN1/... RUN2/... RUN3/...
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tdrl.algos import ga_ddpg
from tdrl.envs.grasp.env import GraspConfig
from tdrl.replay.grasp import GraspReplay


def split_by_episode(state: dict[str, Any], share: float) -> tuple[GraspReplay, GraspReplay]:
    """(train, held-out) replays: the dataset's last episodes, ≈ `share` of its steps, held out."""
    n = int(state["size"])
    ends = np.flatnonzero(state["terminated"][:n].numpy()) + 1  # one past each episode's end
    cut = int(ends[np.searchsorted(ends, int(n * (1.0 - share))) - 1])
    parts = []
    for lo, hi in ((0, cut), (cut, n)):
        part = {k: v[lo:hi] if torch.is_tensor(v) and v.dim() and len(v) == n else v
                for k, v in state.items()}
        part |= {"size": hi - lo, "pos": 0}
        replay = GraspReplay(hi - lo, state["points"].shape[1], True, seed=1)
        replay.load_state_dict(part)
        parts.append(replay)
    return parts[0], parts[1]


def wrist_yaw_deg(goal: torch.Tensor) -> np.ndarray:
    """Rotation about the EE's z axis (degrees) that turns its closing axis y onto the goal's."""
    y = goal[:, :3, 1].numpy()
    return np.degrees(np.arctan2(-y[:, 0], y[:, 1]))


def principal_axis_turn_deg(points: torch.Tensor) -> np.ndarray:
    """Per cloud (B, N, 3): the turn about the EE's z axis, in (−90°, 90°], that brings its
    closing axis y onto the minor principal axis of the points' xy coordinates."""
    xy = points[..., :2] - points[..., :2].mean(dim=1, keepdim=True)
    _, vectors = torch.linalg.eigh(xy.transpose(1, 2) @ xy)  # ascending eigenvalues
    minor = vectors[..., 0].numpy()
    return (np.degrees(np.arctan2(-minor[:, 0], minor[:, 1])) + 90.0) % 180.0 - 90.0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("datasets", type=Path, nargs="+",
                   help="expert_dataset.pt files (a ga_ddpg run writes one); several are joined "
                        "in order, so the last one's last episodes are held out")
    p.add_argument("--updates", type=int, default=4_000)
    p.add_argument("--eval-every", type=int, default=1_000)
    p.add_argument("--held-out", type=float, default=0.1, help="share of episodes held out")
    p.add_argument("--seed", type=int, default=0)
    ns = p.parse_args()
    torch.manual_seed(ns.seed)
    states = [ga_ddpg.load_expert_dataset(path) for path in ns.datasets]
    state = {k: torch.cat([st[k][:int(st["size"])] for st in states])
             for k in GraspReplay._ARRAYS} | {"size": sum(int(st["size"]) for st in states),
                                               "pos": 0, "generator": states[0]["generator"]}
    train, held_out = split_by_episode(state, ns.held_out)
    # the preset's encoder, batch and step size (configs/ga_ddpg/tdrl-PandaGrasp-v0.yaml)
    cfg = ga_ddpg.Config(env_kwargs={"num_points": state["points"].shape[1],
                                     "include_gripper_points": True},
                         point_widths=(32, 64, 128), batch_size=64, use_rl=False, seed=ns.seed)
    bounds = GraspConfig()  # the env's action bounds, as the env gives them to GA-DDPG
    agent = ga_ddpg.GADDPG(cfg, bounds.max_translation, np.deg2rad(bounds.max_rotation_deg))
    val = held_out.batch(torch.arange(min(len(held_out), 2_000)))
    labels = val.expert_act.numpy()
    yaw = wrist_yaw_deg(val.goal)
    mid = (np.abs(yaw) > 15) & (np.abs(yaw) < 75) & (val.goal[:, 2, 2].numpy() > 0.9)
    print(f"{len(train)} training steps, {len(held_out)} held out; "
          f"{int(mid.sum())} held-out top-down states with 15-75° of wrist rotation to go")
    # references: how the labels follow the goal, and what the cloud's principal axis tells
    print(f"labels' wrist rotation vs the goal's yaw: correlation "
          f"{np.corrcoef(labels[:, 5], yaw)[0, 1]:.2f}; sign of the turn onto the cloud's "
          f"minor axis (in the EE's xy plane) agrees with the label's on "
          f"{np.mean(np.sign(principal_axis_turn_deg(val.obs.points[mid])) == np.sign(yaw[mid])):.2f}"
          f" of those states")
    print("updates | L_POSE (m) | corr tx ty tz rx ry rz | |rot| predicted / labelled | "
          "wrist sign agreement")
    start = time.process_time()
    for i in range(1, ns.updates + 1):
        agent.update(train.sample(cfg.batch_size), critic=False)
        if i % ns.eval_every and i != ns.updates:
            continue
        with torch.no_grad():
            pred = agent.actor(val.obs)
            l_pose = float(ga_ddpg.bc_loss(pred, val, agent.control_points, agent.max_t,
                                           agent.max_r))
        pred = pred.numpy()
        corr = " ".join(f"{np.corrcoef(pred[:, k], labels[:, k])[0, 1]:+.2f}" for k in range(6))
        agree = float(np.mean(np.sign(pred[mid, 5]) == np.sign(yaw[mid])))
        line = (f"{i:7d} | {l_pose:.4f} | {corr} | {np.abs(pred[:, 3:]).mean():.3f} / "
                f"{np.abs(labels[:, 3:]).mean():.3f} | {agree:.2f}")
        print(line)
    print(f"{time.process_time() - start:.0f} CPU s")


if __name__ == "__main__":
    main()
