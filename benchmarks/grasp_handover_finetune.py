"""GA-DDPG and BC + DAgger fine-tuned with moving objects, from the shipped `pretrained/ga_ddpg`.

Per seed: fine-tune with `configs/ga_ddpg/tdrl-PandaGrasp-v0-handover.yaml` on one shared
D_expert of 300 handover expert episodes, then evaluate on 200 held-out test episodes with the
object handed over and with it resting. One JSON record per variant and object motion, mean ±
standard error over seeds, in ``benchmarks/results/grasp/``:

    python benchmarks/grasp_handover_finetune.py --runs /tmp/ft --seeds 0 1 2
    python benchmarks/grasp_handover_finetune.py --runs /tmp/ft --seeds 0 1 2 --variant bc_dagger
    python benchmarks/grasp_handover_finetune.py --runs /tmp/ft --seeds 0 1 2 --record-only
    python benchmarks/grasp_handover_finetune.py --runs /tmp/ft --seeds 0 1 2 --variant bc_dagger_age

The ``*_age`` variants observe the last two camera frames with each point's age (env options
``cloud_memory=2,point_age=true``; ``bc_dagger_age3`` the last three): their D_expert is
collected with that observation, and the checkpoint's first PointNet layers gain a
zero-initialised column for the age.

`--record-only` writes the records from runs already evaluated under ``--runs`` (each run's
``<run>.handover.json`` / ``<run>.static.json`` are `tdrl eval --json` outputs and
``<run>.walls.json`` the wall seconds of its train and evaluations).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import write_record  # benchmarks/ is not a package

ROOT = Path(__file__).resolve().parents[1]
PRESET = "configs/ga_ddpg/tdrl-PandaGrasp-v0-handover.yaml"
OBSERVATIONS = {  # name: (collect env options, dataset file, train flags)
    "latest": ("motion=handover,cloud_memory=1", "handover_train300.npz", []),
    "age": ("motion=handover,cloud_memory=2,point_age=true", "handover_age_train300.npz",
            ["--env-kwargs", "num_points=256,include_gripper_points=true,cloud_memory=2,"
             "point_age=true"]),
    "age3": ("motion=handover,cloud_memory=3,point_age=true", "handover_age3_train300.npz",
             ["--env-kwargs", "num_points=256,include_gripper_points=true,cloud_memory=3,"
              "point_age=true"]),
}
VARIANTS = {  # name: (title, observation, extra train flags, record name)
    "ft": ("GA-DDPG fine-tuned with moving objects", "latest", [], "ga_ddpg"),
    "bc_dagger": ("BC + DAgger fine-tuned with moving objects", "latest", ["--use-rl", "false"],
                  "bc_dagger"),
    "ft_age": ("GA-DDPG fine-tuned with moving objects, last two frames with point ages", "age",
               [], "ga_ddpg_point_age"),
    "bc_dagger_age": ("BC + DAgger fine-tuned with moving objects, last two frames with point "
                      "ages", "age", ["--use-rl", "false"], "bc_dagger_point_age"),
    "bc_dagger_age3": ("BC + DAgger fine-tuned with moving objects, last three frames with point "
                       "ages", "age3", ["--use-rl", "false"], "bc_dagger_point_age3"),
}
EVALS = {"handover": ["--env-kwargs", "motion=handover"], "static": []}


def collect_argv(variant: str, runs: Path) -> list[str]:
    options, data, _ = OBSERVATIONS[VARIANTS[variant][1]]
    return ["tdrl", "grasp", "collect", "--episodes", "300", "--split", "train", "--seed", "20000",
            "--noise", "0.1", "--num-points", "256", "--gripper-points", "--env-kwargs", options,
            "--tilts-deg", "0", "--json", "--out", str(runs / data)]


def _run(argv: list[str]) -> tuple[str, float]:
    tick = time.perf_counter()
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([str(Path(sys.executable).with_name("tdrl")), *argv[1:]], cwd=ROOT,
                          env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({done.returncode}): {done.stderr.strip()}")
    return done.stdout, time.perf_counter() - tick


def train_argv(variant: str, seed: int | str, runs: Path) -> list[str]:
    _, data, flags = OBSERVATIONS[VARIANTS[variant][1]]
    return ["tdrl", "train", "ga_ddpg", "--config", PRESET, "--seed", str(seed), "--dataset",
            str(runs / data), "--run-dir", str(runs / f"{variant}_s{seed}"), "--quiet",
            *VARIANTS[variant][2], *flags]


def eval_argv(run: Path | str, motion: str) -> list[str]:
    return ["tdrl", "eval", str(run), "--split", "test", "--episodes", "200", "--json",
            *EVALS[motion]]


def run_seed(variant: str, seed: int, runs: Path) -> None:
    """Train and evaluate one seed, leaving its results beside its run dir."""
    collect = collect_argv(variant, runs)
    if not Path(collect[-1]).exists():
        out, wall = _run(collect)
        Path(f"{collect[-1]}.json").write_text(json.dumps({**json.loads(out), "wall_s": wall}))
    run = runs / f"{variant}_s{seed}"
    walls = {"train": _run(train_argv(variant, seed, runs))[1]}
    for motion in EVALS:
        out, walls[motion] = _run(eval_argv(run, motion))
        Path(f"{run}.{motion}.json").write_text(out)
    Path(f"{run}.walls.json").write_text(json.dumps(walls))


def record(variant: str, seeds: list[int], runs: Path, commit: str | None = None) -> None:
    """One record per object motion: mean ± s.e. over seeds of the 200-episode success rates."""
    for motion in EVALS:
        rates, walls, runs_info = [], [], {}
        for seed in seeds:
            run = runs / f"{variant}_s{seed}"
            result = json.loads(Path(f"{run}.{motion}.json").read_text())
            wall = json.loads(Path(f"{run}.walls.json").read_text())
            rates.append(float(result["success_rate"]))
            walls.append(wall["train"] + wall[motion])
            runs_info[str(seed)] = {"success_rate": rates[-1], "train_wall_s": round(wall["train"], 1),
                                   "eval_wall_s": round(wall[motion], 1),
                                   "successes": result["successes"]}
        mean = sum(rates) / len(rates)
        se = (math.sqrt(sum((r - mean) ** 2 for r in rates) / (len(rates) - 1) / len(rates))
              if len(rates) > 1 else None)
        command = "OMP_NUM_THREADS=1 " + " && ".join(" ".join(argv) for argv in (
            collect_argv(variant, runs), train_argv(variant, "{seed}", runs),
            eval_argv(runs / f"{variant}_s{{seed}}", motion)))
        where = "handed-over" if motion == "handover" else "resting"
        write_record("grasp", f"{VARIANTS[variant][3]}_handover_finetune_{motion}",
                     title=f"{VARIANTS[variant][0]}, {where} objects, test split",
                     metric="success_rate", value=mean, se=se, seeds=seeds, n_episodes=200,
                     command=command, wall_s=round(sum(walls), 1), commit=commit,
                     extra={"per_seed": rates, "runs": runs_info, "se_over": "seeds",
                            "init": "pretrained/ga_ddpg", "preset": PRESET,
                            "episode_seeds": "tdrl.evaluation.episode_seed(0, i, stream=1)"})
        print(f"{variant} {motion}: {100 * mean:.1f}% ± {100 * (se or 0):.1f} over seeds {seeds}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, required=True, help="folder for the data and runs")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--variant", choices=sorted(VARIANTS), default="ft")
    parser.add_argument("--record-only", action="store_true", help="only write the records")
    parser.add_argument("--commit", default=None, help="the commit the runs ran (default: HEAD)")
    args = parser.parse_args()
    args.runs.mkdir(parents=True, exist_ok=True)
    if not args.record_only:
        for seed in args.seeds:
            run_seed(args.variant, seed, args.runs)
    record(args.variant, args.seeds, args.runs, args.commit)


if __name__ == "__main__":
    main()
