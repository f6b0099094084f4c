"""Published-scale runs: SAC or TD3 on HalfCheetah-v5 to 300k steps, three seeds, set against the
figures Tianshou's MuJoCo benchmark publishes for the same algorithm at equal steps.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/published_runs.py --algo sac --record
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/published_runs.py --algo td3 --record

The seeds train as one `tdrl train ALGO --seeds 0-2` group (networks stacked in one process) with
the shipped preset, into `--run-dir` (default runs/published/ALGO-HalfCheetah-v5-seeds0-2).
A group already there is resumed (checkpoints every 20k steps make a stopped run continue
exactly), and one that has reached --steps is only read. `--upto N` records the curve as far as
step N when a run could not finish. Writes `offpolicy/<algo>_halfcheetah_300k` and the figure
docs/img/<algo>_halfcheetah_300k.png.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from tdrl.multiseed import is_group_dir, resume_seeds, train_seeds
from tdrl.plotting import read_metrics, save_figure

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import command_line, write_record

ROOT = Path(__file__).resolve().parent.parent
ENV = "HalfCheetah-v5"
# Tianshou's MuJoCo benchmark (examples/mujoco, HalfCheetah-v3, 10 seeds): mean return at
# 100k and 300k env steps, as its README tabulates them
TIANSHOU = {"sac": {100_000: 6500.0, 300_000: 9100.0}, "td3": {100_000: 5300.0, 300_000: 7500.0}}


def seed_curves(group: Path, seeds: list[int], upto: int | None) -> dict[str, Any]:
    """Per seed: evaluation steps and returns, and the wall and CPU seconds the run took."""
    out: dict[str, Any] = {}
    for seed in seeds:
        data = read_metrics(group / f"seed_{seed}")
        have = ~np.isnan(data["eval/return_mean"])
        if upto is not None:
            have &= data["step"] <= upto
        keep = data["step"] <= (upto if upto is not None else np.inf)
        out[str(seed)] = {"steps": data["step"][have].astype(int).tolist(),
                          "eval_return": np.round(data["eval/return_mean"][have], 1).tolist(),
                          "wall_s": float(np.nanmax(data["wall_time"][keep])),
                          "cpu_s": float(np.nanmax(data["charts/process_time"][keep]))}
    return out


def at_step(curves: dict[str, Any], step: int) -> list[float]:
    return [c["eval_return"][c["steps"].index(step)] for c in curves.values() if step in c["steps"]]


def mean_se(values: list[float]) -> tuple[float, float | None]:
    se = statistics.stdev(values) / len(values) ** 0.5 if len(values) > 1 else None
    return statistics.mean(values), se


def draw(algo: str, curves: dict[str, Any], out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for seed, c in curves.items():
        ax.plot(np.asarray(c["steps"]) / 1e3, c["eval_return"], lw=1.2, label=f"tdrl, seed {seed}")
    ref = TIANSHOU[algo]
    ax.scatter([s / 1e3 for s in ref], list(ref.values()), marker="x", color="black", zorder=3,
               label="Tianshou (v3, 10 seeds)")
    ax.set_xlabel("env steps (thousands)")
    ax.set_ylabel("evaluation return (10 episodes)")
    ax.set_title(f"{algo.upper()} on {ENV}, preset, seeds stacked in one process")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    return save_figure(fig, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", choices=sorted(TIANSHOU), required=True)
    parser.add_argument("--seeds", default="0-2")
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--run-dir", type=Path)
    parser.add_argument("--upto", type=int, help="record the curve up to this step only")
    parser.add_argument("--record", action="store_true", help="write the record and the figure")
    args = parser.parse_args()
    group = args.run_dir or Path("runs/published") / f"{args.algo}-{ENV}-seeds{args.seeds}"
    if args.upto is None:
        overrides = {"total_steps": args.steps, "checkpoint_every": 20_000}
        if is_group_dir(group):
            results = resume_seeds(group, **overrides)
        else:
            results = train_seeds(args.algo, ENV, args.seeds, run_dir=group, **overrides)
        seeds = [r.config.seed for r in results]
    else:
        seeds = sorted(int(p.name.split("_")[1]) for p in group.glob("seed_*"))
    curves = seed_curves(group, seeds, args.upto)
    last = min(c["steps"][-1] for c in curves.values())
    marks = {step: mean_se(at_step(curves, step)) for step in sorted({100_000, 200_000, last})
             if step <= last}
    for step, (mean, se) in marks.items():
        print(f"{args.algo} {ENV} at {step}: {mean:.0f} ± {se or 0:.0f} "
              f"(Tianshou: {TIANSHOU[args.algo].get(step, '—')})")
    wall = max(c["wall_s"] for c in curves.values())
    print(f"wall {wall / 3600:.2f} h for {len(seeds)} seeds in one process")
    if not args.record:
        return
    value, se = marks[last]
    write_record(
        "offpolicy", f"{args.algo}_halfcheetah_300k",
        title=(f"{args.algo.upper()} {ENV} preset, {len(seeds)} seeds stacked in one process: "
               f"evaluation return at {last // 1000}k steps (Tianshou at 300k: "
               f"{TIANSHOU[args.algo][300_000]:.0f})"),
        metric=f"eval return at {last // 1000}k steps (mean over seeds)", value=round(value, 1),
        se=None if se is None else round(se, 1), seeds=seeds, n_episodes=10,
        command=(f"tdrl train {args.algo} --env {ENV} --seeds {args.seeds} "
                 f"--total-steps {args.steps} --checkpoint-every 20000"),
        wall_s=round(wall, 1),
        extra={"curves": curves, "script": command_line(("--record",)),
               "at_step": {str(s): {"mean": round(m, 1), "se": None if e is None else round(e, 1)}
                           for s, (m, e) in marks.items()},
               "reference": {"source": "Tianshou MuJoCo benchmark, HalfCheetah-v3, 10 seeds",
                             "eval_return": {str(k): v for k, v in TIANSHOU[args.algo].items()}}})
    print(draw(args.algo, curves, ROOT / "docs" / "img" / f"{args.algo}_halfcheetah_300k.png"))


if __name__ == "__main__":
    main()
