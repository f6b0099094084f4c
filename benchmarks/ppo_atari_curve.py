"""PPO's Atari preset on a short budget: the learning curve of real game scores, and its figure.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ppo_atari_curve.py --env ALE/Pong-v5 \
        --steps 200000 --seed 0 --record

trains `tdrl train ppo --env ALE/Pong-v5` (the CleanRL ppo_atari preset, lr annealed over the
given steps) and records the games it played while training, binned by 20k steps, with the
final evaluation of the deterministic policy, the wall time and steps/s. The curve is
`train/episode_return`, the return of a training episode: a lost life ends one and rewards are
clipped to their sign, so it is the game score only for games without lives and with ±1
rewards, as Pong. `--from-run DIR` records a run
made before with the same command (`tdrl train ppo --env ALE/Pong-v5 --total-steps N
--run-dir DIR`) instead of training again. The figure goes to docs/img/ppo_<game>_curve.png.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

import tdrl

BIN = 20_000


def read_run(run_dir: Path) -> tuple[list[int], list[float], dict[str, Any]]:
    """(step, game score) of every whole game logged in training, and the run's last numbers:
    final evaluation, wall time (metrics.csv's wall_time), mean steps/s (charts/sps)."""
    steps, scores, sps = [], [], []
    last: dict[str, Any] = {}
    with open(run_dir / "metrics.csv", newline="") as f:
        for row in csv.DictReader(f):
            if row.get("train/episode_return"):
                steps.append(int(row["step"]))
                scores.append(float(row["train/episode_return"]))
            if row.get("charts/sps"):
                sps.append(float(row["charts/sps"]))
            if row.get("eval/return_mean"):
                last["eval_return_mean"] = float(row["eval/return_mean"])
            last["wall_time"] = float(row["wall_time"])
    last["sps"] = round(float(np.mean(sps)), 1) if sps else None
    return steps, scores, last


def binned(steps: list[int], scores: list[float], total: int, width: int = BIN
           ) -> list[dict[str, float]]:
    """Mean score and number of logged rows per bin of `width` steps up to `total` (the last
    rollout, which ends a little past `total`, counts in the last bin)."""
    out = []
    s, v = np.minimum(np.asarray(steps), total), np.asarray(scores)
    for lo in range(0, total, width):
        inside = (s > lo) & (s <= lo + width)
        if inside.any():
            out.append({"step": lo + width, "score": round(float(v[inside].mean()), 2),
                        "rows": int(inside.sum())})
    return out


def figure(bins: list[dict[str, float]], env: str, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tdrl.plotting import save_figure

    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot([b["step"] for b in bins], [b["score"] for b in bins], marker="o")
    ax.set_xlabel("env steps (agent steps, 4 frames each)")
    ax.set_ylabel("game score while training")
    if env.startswith("ALE/Pong"):  # a Pong score lies in [−21, 21]: show how far from −21
        ax.set_ylim(-21.5, max(-15.0, max(b["score"] for b in bins) + 1.0))
    ax.set_title(f"PPO, {env}, Atari preset")
    ax.grid(alpha=0.3)
    return save_figure(fig, out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--env", default="ALE/Pong-v5")
    p.add_argument("--steps", type=int, default=200_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--run-dir", type=Path, default=None)
    p.add_argument("--from-run", type=Path, default=None,
                   help="record this finished run instead of training")
    p.add_argument("--eval-episodes", type=int, default=3)
    p.add_argument("--record", action="store_true")
    ns = p.parse_args()
    run_dir = ns.from_run
    wall = None
    if run_dir is None:
        run_dir = ns.run_dir or Path(f"runs/ppo_{ns.env.split('/')[-1]}_{ns.steps}")
        t0 = time.perf_counter()
        tdrl.train("ppo", ns.env, run_dir=run_dir, total_steps=ns.steps, seed=ns.seed,
                   eval_episodes=ns.eval_episodes, eval_every=ns.steps // 2)
        wall = time.perf_counter() - t0
    steps, scores, summary = read_run(run_dir)
    bins = binned(steps, scores, ns.steps)
    wall = wall if wall is not None else summary["wall_time"]
    game = ns.env.split("/")[-1].split("-")[0].lower()
    print(json.dumps({"bins": bins, "summary": summary}, indent=1))
    if ns.record:
        from records import command_line, write_record  # benchmarks/ is the script's dir

        img = figure(bins, ns.env, Path(f"docs/img/ppo_{game}_curve.png"))
        first, last = bins[0]["score"], bins[-1]["score"]
        print("wrote", img, write_record(
            "pg", f"ppo_{game}_curve",
            title=f"PPO {ns.env} Atari preset, {ns.steps // 1000}k steps: game score in training",
            metric=f"mean game score in the last {BIN // 1000}k steps (first {BIN // 1000}k: "
                   f"{first})", value=last, seeds=[ns.seed],
            n_episodes=ns.eval_episodes, wall_s=round(wall, 1),
            # --from-run records a run of the same command: state the command that trains it
            command=command_line(drop=("--record",)) if ns.from_run is None else (
                f"OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ppo_atari_curve.py --env "
                f"{ns.env} --steps {ns.steps} --seed {ns.seed}"),
            extra={"bins": bins, "final_eval_return": summary.get("eval_return_mean"),
                   "sps": summary.get("sps"), "steps": ns.steps, "figure": str(img)}))


if __name__ == "__main__":
    main()
