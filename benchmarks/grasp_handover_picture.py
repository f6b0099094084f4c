"""Draw one handed-over object grasped open loop (top row) and closed loop (bottom row).

    .venv/bin/python benchmarks/grasp_handover_picture.py --seed 10003 --out docs/img/handover_strip.png

Both rows replay the same episode (`tdrl/PandaGrasp-v0`, test split, ``motion="handover"``,
``reset(seed=SEED)``): the expert with ``replan="never"`` heads for where the object was at
reset, the one with ``replan="always"`` follows it. The camera stays where it framed the object
at reset, so the object's motion shows; each frame's title gives the time and how far the hand
has carried the object so far.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pybullet as pb

from tdrl.envs.grasp.env import PandaGraspEnv
from tdrl.envs.grasp.expert import ExpertConfig, GraspExpert

WIDTH, HEIGHT = 320, 240


def _frame(env: PandaGraspEnv, target: np.ndarray) -> np.ndarray:
    """A third-person RGB frame (HEIGHT, WIDTH, 3) from a camera fixed on ``target``."""
    b = env.scene.bullet
    view = b.computeViewMatrixFromYawPitchRoll(target.tolist(), 0.45, 70.0, -20.0, 0.0, 2)
    proj = b.computeProjectionMatrixFOV(50.0, WIDTH / HEIGHT, 0.05, 5.0)
    rgb = b.getCameraImage(WIDTH, HEIGHT, view, proj, renderer=pb.ER_TINY_RENDERER)[2]
    return np.asarray(rgb, dtype=np.uint8).reshape(HEIGHT, WIDTH, 4)[..., :3]


def episode(seed: int, replan: str) -> tuple[list[np.ndarray], list[str], bool]:
    """Frames, their titles and the success of one expert episode."""
    env = PandaGraspEnv(split="test", motion="handover")
    expert = GraspExpert(env, ExpertConfig(replan=replan))  # type: ignore[arg-type]
    env.reset(seed=seed)
    start = env.object_pose()[:3, 3]
    centre = env.scene.object_centre()
    target = np.array([centre[0], centre[1], 0.1])

    def title(t: int) -> str:
        moved = 100 * np.linalg.norm(env.object_pose()[:3, 3] - start)
        return f"t = {0.1 * t:.1f} s, moved {moved:.1f} cm"

    frames, titles = [_frame(env, target)], [title(0)]
    done, info, t = False, {}, 0
    while not done:
        _, _, terminated, truncated, info = env.step(expert.action())
        t += 1
        done = terminated or truncated
        frames.append(_frame(env, target))
        titles.append(title(t) if not done else ("lifted" if info["success"] else "missed"))
    env.close()
    return frames, titles, bool(info["success"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=10003)
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--out", type=Path, default=Path("docs/img/handover_strip.png"))
    args = parser.parse_args()
    rows = [("open loop (replan never)", *episode(args.seed, "never")),
            ("closed loop (replan always)", *episode(args.seed, "always"))]
    fig, axes = plt.subplots(2, args.frames, figsize=(2.6 * args.frames, 5.0))
    for row, (label, frames, titles, success) in zip(axes, rows, strict=True):
        picks = [round(i * (len(frames) - 1) / (args.frames - 1)) for i in range(args.frames)]
        for i, (ax, k) in enumerate(zip(row, picks, strict=True)):
            ax.imshow(frames[k])
            ax.set_axis_off()
            ax.set_title(titles[k], fontsize=9)
            if i == 0:
                ax.text(-0.05, 0.5, f"{label}\n{'success' if success else 'failure'}",
                        transform=ax.transAxes, ha="right", va="center", fontsize=10)
    fig.suptitle(f"handed-over object, test split, reset(seed={args.seed})")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90, bbox_inches="tight")
    print(f"wrote {args.out}: open loop success={rows[0][3]}, closed loop success={rows[1][3]}")


if __name__ == "__main__":
    main()
