"""Many seeds in one process: aggregate env steps/s against the number of seeds K.

For SAC and TD3 on Pendulum-v1 with the library defaults (256×256 networks, batch 256, one
gradient step per env step, `--precision auto`), and for DQN on CartPole-v1 with its preset
(`configs/dqn/CartPole-v1.yaml`: 256×256, batch 64, 128 gradient steps every 256 env steps,
Double DQN, learning from step 1,000), one torch thread: `tdrl train ALGO --seeds 0-(K-1)` for
K = 1, 2, 4, 8, 16, and the single-seed `tdrl train ALGO` before and after them (the baseline is
their mean, so a drift of the shared machine's speed shows as their gap). The single-seed DQN is
the run users get, with its hand-written backward and NumPy acting (`tdrl.fast`); the stacked
seeds go through autograd and one batched torch forward for acting.

Measured per run, from the first seed's metrics.csv between the first log row after
`learning_starts` and the last one: aggregate env steps/s = K × steps / wall seconds, and the
same per second of this process's CPU time (what other jobs on a shared machine barely move;
the ratio reported uses it). Each run takes about `--seed-steps` seed-steps after learning
starts (at least `--min-steps` steps), so that every K costs about the same time; DQN's rows are
256 steps apart, so that each measured stretch holds whole training rounds. Every run,
the single-seed ones included, has glibc keep freed memory (`tdrl.fast.keep_heap_memory`, which
`--seeds` sets), so the allocator is the same on both sides.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/multiseed_scaling.py --record
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/multiseed_scaling.py --algos dqn --record
"""

from __future__ import annotations

import argparse
import csv
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

import tdrl
from tdrl.fast import keep_heap_memory
from tdrl.multiseed import train_seeds
from tdrl.utils import resolve_precision

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import command_line, write_record


@dataclass(frozen=True)
class Task:
    """What one algorithm is measured on."""

    env: str
    learning_starts: int  # the random warm-up is not what is measured
    log_every: int  # the rows the rates are read from
    use_preset: bool
    seed_steps: int  # default of --seed-steps
    min_steps: int  # default of --min-steps
    networks: str  # for the record


# SAC / TD3: library defaults; learning_starts ≥ batch 256
PENDULUM = Task("Pendulum-v1", 300, 50, False, 2000, 100, "256x256, batch 256")
TASKS = {"sac": PENDULUM, "td3": PENDULUM, "ddpg": PENDULUM,
         # DQN: the CartPole preset as users run it; one row per training round of 128 updates
         "dqn": Task("CartPole-v1", 1000, 256, True, 32768, 1024,
                     "256x256, batch 64, train_freq 256, gradient_steps 128 (the preset)")}


def hyper(task: Task, steps_after: int) -> dict[str, Any]:
    total = task.learning_starts + steps_after
    out = {"total_steps": total, "learning_starts": task.learning_starts,
           "eval_episodes": 0, "log_every": task.log_every, "checkpoint_every": 0, "threads": 1,
           "use_preset": task.use_preset, "progress": False, "verbose": False}
    return out if task.use_preset else out | {"buffer_size": total}


def rates(run_dir: Path, k: int, task: Task) -> tuple[float, float, int]:
    """(aggregate steps/s of wall time, of CPU time, steps measured) after learning starts."""
    with (run_dir / "metrics.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r.get("charts/process_time")]
    # skip the first burst
    rows = [r for r in rows if int(r["step"]) >= task.learning_starts + task.log_every]
    first, last = rows[0], rows[-1]
    n = int(last["step"]) - int(first["step"])
    wall = float(last["wall_time"]) - float(first["wall_time"])
    cpu = float(last["charts/process_time"]) - float(first["charts/process_time"])
    return k * n / wall, k * n / cpu, n


def steps_for(k: int, seed_steps: int, min_steps: int, task: Task) -> int:
    """Steps after learning starts, ending on a log row: whole rows, plus the skipped one."""
    n = max(min_steps, seed_steps // k)
    last = -(-(task.learning_starts + n) // task.log_every) * task.log_every + task.log_every
    return last - task.learning_starts


def run(algo: str, k: int | None, seed_steps: int, min_steps: int, root: Path) -> dict[str, Any]:
    """k = None: the single-seed `tdrl train`; else `--seeds 0-(k-1)`."""
    task = TASKS[algo]
    n = steps_for(k or 1, seed_steps, min_steps, task)
    t0 = time.perf_counter()
    if k is None:
        result = tdrl.train(algo, task.env, seed=0, run_dir=root / f"{algo}-single-{t0}",
                            **hyper(task, n))
        run_dir = result.run_dir
    else:
        results = train_seeds(algo, task.env, tuple(range(k)),
                              run_dir=root / f"{algo}-k{k}-{t0}", **hyper(task, n))
        run_dir = results[0].run_dir
    wall_sps, cpu_sps, measured = rates(run_dir, k or 1, task)
    shutil.rmtree(run_dir.parent if k is not None else run_dir, ignore_errors=True)
    out = {"algo": algo, "k": k, "steps": measured, "sps_wall": round(wall_sps, 1),
           "sps_cpu": round(cpu_sps, 1), "wall_s": round(time.perf_counter() - t0, 1)}
    print(out, flush=True)
    return out


def critic_step_ms(k: int, hidden: tuple[int, ...], repeats: int = 40) -> dict[str, float]:
    """One forward + backward of K seeds' twin critics (Pendulum's 3 + 1 inputs, batch 256), as
    tdrl stacks them (`StackedQEnsemble`: one `baddbmm` per layer for all K·2 members) and as
    `torch.func.vmap` over `functional_call` of one seed's `QEnsemble` would: ms per step."""
    from torch.func import functional_call, vmap

    from tdrl.nets import QEnsemble, StackedQEnsemble

    ensembles = [QEnsemble(2, 3, 1, hidden) for _ in range(k)]
    stacked = StackedQEnsemble(ensembles)
    params = list(stacked.parameters())
    names = [n for n, _ in ensembles[0].named_parameters()]
    obs, act = torch.randn(k, 256, 3), torch.randn(k, 256, 1)

    def bmm() -> None:
        torch.autograd.grad(stacked(obs, act).square().mean(), params)

    def vmapped() -> None:
        q = vmap(lambda ps, o, a: functional_call(ensembles[0], dict(zip(names, ps, strict=True)),
                                                  (o, a)))(params, obs, act)
        torch.autograd.grad(q.square().mean(), params)

    out = {}
    for name, fn in (("bmm", bmm), ("vmap", vmapped), ("bmm_again", bmm)):
        for _ in range(5):
            fn()
        t0 = time.process_time()
        for _ in range(repeats):
            fn()
        out[name] = round((time.process_time() - t0) / repeats * 1e3, 3)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", nargs="+", default=["sac", "td3"], choices=sorted(TASKS))
    p.add_argument("--ks", nargs="+", type=int, default=[1, 2, 4, 8, 16])
    p.add_argument("--seed-steps", type=int,
                   help="seed-steps after learning starts per run (K × steps); default: 2000 "
                        "(Pendulum), 32768 (DQN CartPole)")
    p.add_argument("--min-steps", type=int,
                   help="steps per run at least; default: 100 (Pendulum), 1024 (DQN CartPole)")
    p.add_argument("--record", action="store_true", help="write benchmarks/results/multiseed/")
    ns = p.parse_args()
    torch.set_num_threads(1)
    # `--seeds` sets it; set for every run here, so the single-seed baseline has it too
    heap = keep_heap_memory()
    precision = resolve_precision("auto", torch.device("cpu"))
    t_start = time.perf_counter()
    if {"sac", "td3", "ddpg"} & set(ns.algos):
        kernel_comparison(ns.record)
    with tempfile.TemporaryDirectory(prefix="tdrl-multiseed-") as tmp:
        root = Path(tmp)
        for algo in ns.algos:
            task = TASKS[algo]
            seed_steps = ns.seed_steps or task.seed_steps
            min_steps = ns.min_steps or task.min_steps
            t_algo = time.perf_counter()
            before = run(algo, None, seed_steps, min_steps, root)
            points = [run(algo, k, seed_steps, min_steps, root) for k in ns.ks]
            after = run(algo, None, seed_steps, min_steps, root)
            single = (before["sps_cpu"] + after["sps_cpu"]) / 2
            single_wall = (before["sps_wall"] + after["sps_wall"]) / 2
            print(f"{algo}: single-seed {single:.1f} steps per CPU-second "
                  f"(before {before['sps_cpu']}, after {after['sps_cpu']})")
            for pt in points:
                print(f"  K={pt['k']:2d}: {pt['sps_cpu']:7.1f} aggregate steps per CPU-second, "
                      f"{pt['sps_cpu'] / single:.2f}× single-seed")
            if not ns.record:
                continue
            env = task.env.split("-")[0]
            for pt in points:
                write_record(
                    "multiseed", f"{algo}_{env.lower()}_k{pt['k']:02d}",
                    title=f"{algo.upper()} {task.env}, {pt['k']} seed{'s' if pt['k'] > 1 else ''} "
                          f"in one process: {pt['sps_cpu']:,.0f} aggregate steps per CPU-second "
                          f"(one single-seed run: {single:,.0f})",
                    metric="aggregate env steps per CPU-second after learning starts, ratio to "
                           "one single-seed run",
                    value=round(pt["sps_cpu"] / single, 2), seeds=list(range(pt["k"])),
                    command=command_line(), wall_s=pt["wall_s"],
                    extra={"k": pt["k"], "aggregate_sps_cpu": pt["sps_cpu"],
                           "aggregate_sps_wall": pt["sps_wall"], "steps_per_seed": pt["steps"],
                           "single_seed_sps_cpu": [before["sps_cpu"], after["sps_cpu"]],
                           "single_seed_sps_wall": round(single_wall, 1),
                           "ratio_wall": round(pt["sps_wall"] / single_wall, 2),
                           "precision": precision, "networks": task.networks,
                           "threads": 1, "keep_heap_memory": heap})
            print(f"{algo}: {time.perf_counter() - t_algo:.0f} s")
    print(f"total {time.perf_counter() - t_start:.0f} s")


def kernel_comparison(record: bool) -> None:
    """Stacked baddbmm against torch.func.vmap for twin critics (the actor-critics' layers)."""
    kernels = {f"k{k}_{'x'.join(map(str, h))}": critic_step_ms(k, h)
               for h in ((64, 64), (256, 256)) for k in (1, 8)}
    print("critic forward + backward, ms (stacked baddbmm vs vmap):", kernels, flush=True)
    if record:
        k8 = kernels["k8_256x256"]
        write_record(
            "multiseed", "stacked_bmm_vs_vmap",
            title="8 seeds' twin critics (256×256, batch 256), forward + backward: stacked "
                  f"baddbmm {k8['bmm']:.1f} ms, torch.func.vmap {k8['vmap']:.1f} ms",
            metric="speed ratio stacked baddbmm / vmap (CPU time per step)",
            value=round(k8["vmap"] / ((k8["bmm"] + k8["bmm_again"]) / 2), 2),
            command=command_line(), extra={"ms_per_step": kernels, "threads": 1})


if __name__ == "__main__":
    main()
