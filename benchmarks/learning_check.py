"""The headline learning results, re-measured in one command, written as records.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/learning_check.py --record            # all
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/learning_check.py --only sac td3 --seeds 0 1 2
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/learning_check.py --only sac td3 --stacked --record

Each task trains the shipped preset (with the budget stated below) for every seed and reads the
evaluations from the run's metrics.csv:

- dqn:  DQN CartPole-v1 preset (50k steps, evaluation every 5k): seeds whose best evaluation
        reaches 500 (best.pt keeps that policy);
- sac, td3: Pendulum-v1 preset at 15k steps (evaluation every 2.5k): mean final return;
- ppo:  PPO CartPole-v1 preset (100k steps): mean final return.

--stacked trains the seeds of sac / td3 as one `tdrl train ALGO --seeds` group (networks stacked
in one process) and records `multiseed/pendulum_return_<algo>_stacked`, to set beside the
one-seed-per-process record of the same task.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import tdrl
from records import RESULTS_DIR, command_line, write_record

TASKS: dict[str, dict[str, Any]] = {
    "dqn": {"algo": "dqn", "env": "CartPole-v1", "overrides": {},
            "record": ("dqn", "cartpole_preset_solved"),
            "title": "DQN CartPole-v1 preset (zoo + Double DQN): return 500 within 50k steps"},
    "sac": {"algo": "sac", "env": "Pendulum-v1",
            "overrides": {"total_steps": 15_000, "eval_every": 2_500},
            "record": ("offpolicy", "pendulum_return_sac"),
            "title": "SAC Pendulum-v1 preset: evaluation return at 15k steps"},
    "td3": {"algo": "td3", "env": "Pendulum-v1",
            "overrides": {"total_steps": 15_000, "eval_every": 2_500},
            "record": ("offpolicy", "pendulum_return_td3"),
            "title": "TD3 Pendulum-v1 preset: evaluation return at 15k steps"},
    "ppo": {"algo": "ppo", "env": "CartPole-v1", "overrides": {},
            "record": ("pg", "ppo_cartpole_solved"),
            "title": "PPO CartPole-v1 preset: final evaluation return at 100k steps"},
}


def eval_curve(run_dir: Path) -> tuple[list[int], list[float]]:
    steps, returns = [], []
    with (run_dir / "metrics.csv").open() as f:
        for row in csv.DictReader(f):
            if row.get("eval/return_mean"):
                steps.append(int(float(row["step"])))
                returns.append(float(row["eval/return_mean"]))
    return steps, returns


STACKABLE = ("sac", "td3")


def run_stacked(name: str, seeds: list[int], root: Path) -> dict[str, Any]:
    """The seeds as one `--seeds` group: one process, networks stacked."""
    from tdrl.multiseed import train_seeds

    task = TASKS[name]
    curves: dict[str, list[float]] = {}
    steps: list[int] = []
    t0 = time.perf_counter()
    results = train_seeds(task["algo"], task["env"], tuple(seeds), run_dir=root / f"{name}-group",
                          progress=False, verbose=False, **task["overrides"])
    for result in results:
        steps, curves[str(result.config.seed)] = eval_curve(result.run_dir)
        print(f"{name} seed {result.config.seed} (stacked): {curves[str(result.config.seed)]}",
              flush=True)
    return {"curves": curves, "steps": steps, "summaries": [r.summary for r in results],
            "wall_s": time.perf_counter() - t0}


def run_task(name: str, seeds: list[int], root: Path, stacked: bool = False) -> dict[str, Any]:
    if stacked:
        return run_stacked(name, seeds, root)
    task = TASKS[name]
    curves: dict[str, list[float]] = {}
    steps: list[int] = []
    summaries = []
    t0 = time.perf_counter()
    for seed in seeds:
        result = tdrl.train(task["algo"], task["env"], seed=seed, run_dir=root / f"{name}-{seed}",
                            progress=False, verbose=False, **task["overrides"])
        steps, curves[str(seed)] = eval_curve(result.run_dir)
        summaries.append(result.summary)
        print(f"{name} seed {seed}: {curves[str(seed)]}", flush=True)
    return {"curves": curves, "steps": steps, "summaries": summaries,
            "wall_s": time.perf_counter() - t0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=list(TASKS), default=list(TASKS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--stacked", action="store_true",
                        help=f"train the seeds as one --seeds group ({', '.join(STACKABLE)})")
    parser.add_argument("--record", action="store_true", help="write benchmarks/results records")
    args = parser.parse_args()
    if args.stacked and not set(args.only) <= set(STACKABLE):
        parser.error(f"--stacked takes --only among {', '.join(STACKABLE)}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.only:
            out = run_task(name, args.seeds, Path(tmp), args.stacked)
            task = TASKS[name]
            finals = [c[-1] for c in out["curves"].values()]
            seed_flag = (f"--seeds {','.join(map(str, args.seeds))}" if args.stacked
                         else "--seed S")
            command = (f"tdrl train {task['algo']} --env {task['env']} {seed_flag} "
                       + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in task["overrides"].items()))
            extra: dict[str, Any] = {"steps": out["steps"], "eval_return": out["curves"],
                                     "script": command_line()}
            if name == "dqn":
                best = [max(c) for c in out["curves"].values()]
                value, se, metric = sum(b >= 500 for b in best), None, \
                    "seeds whose best evaluation reaches 500"
                extra |= {"of_seeds": len(best), "final_eval_500": sum(f >= 500 for f in finals)}
            else:
                value = statistics.mean(finals)
                se = statistics.stdev(finals) / len(finals) ** 0.5 if len(finals) > 1 else None
                metric = "final evaluation return (mean over seeds)"
            if "precision" in out["summaries"][0]:
                extra["precision"] = out["summaries"][0]["precision"]
            print(f"{name}: {metric} = {value} (se {se}), {out['wall_s']:.0f} s", flush=True)
            if args.record:
                group, rec = task["record"]
                title = task["title"]
                if args.stacked:  # set beside the one-seed-per-process record of the task
                    alone = json.loads((RESULTS_DIR / group / f"{rec}.json").read_text())
                    extra["one_seed_per_process"] = {k: alone[k] for k in ("id", "value", "se")}
                    group, rec = "multiseed", f"{rec}_stacked"
                    title += (f", {len(args.seeds)} seeds stacked in one process (--seeds); "
                              f"one seed per process: {alone['value']:.1f} ± {alone['se']:.1f}")
                write_record(group, rec, title=title, metric=metric, value=value, se=se,
                             seeds=args.seeds, n_episodes=10, command=command,
                             wall_s=round(out["wall_s"], 1), extra=extra)


if __name__ == "__main__":
    main()
