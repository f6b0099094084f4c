"""Draw one expert grasp of a held-out object as a strip of third-person frames.

    .venv/bin/python benchmarks/grasp_expert_picture.py --split test --seed 3 --out docs/img/expert_grasp.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from tdrl.envs.grasp.env import PandaGraspEnv
from tdrl.envs.grasp.expert import GraspExpert


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--split", default="test")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--out", type=Path, default=Path("docs/img/expert_grasp.png"))
    args = parser.parse_args()
    env = PandaGraspEnv(split=args.split, render_mode="rgb_array")
    expert = GraspExpert(env)
    env.reset(seed=args.seed)
    frames, done, info = [env.render()], False, {}
    while not done:
        _, _, terminated, truncated, info = env.step(expert.action())
        frames.append(env.render())
        done = terminated or truncated
    picks = [frames[round(i * (len(frames) - 1) / (args.frames - 1))] for i in range(args.frames)]
    fig, axes = plt.subplots(1, len(picks), figsize=(3 * len(picks), 2.6))
    for i, (ax, frame) in enumerate(zip(axes, picks, strict=True)):
        ax.imshow(frame)
        ax.set_axis_off()
        ax.set_title("lifted" if i == len(picks) - 1 and info.get("success") else f"frame {i}")
    fig.suptitle(f"expert grasp, {args.split} split object {info.get('object')}, "
                 f"success={info.get('success')}")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out} ({len(frames)} frames, success={info.get('success')})")


if __name__ == "__main__":
    main()
