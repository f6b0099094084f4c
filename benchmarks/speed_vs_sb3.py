"""tdrl vs Stable-Baselines3 speed: every row of the speed table in one command.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/speed_vs_sb3.py
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/speed_vs_sb3.py --rows sac_pendulum dqn_pong \
        --steps-scale 0.25 --record

Rows: DDPG, TD3 and SAC on Pendulum-v1 and HalfCheetah-v5 (256×256, batch 256), DQN CartPole-v1
(zoo settings), PPO CartPole-v1 and HalfCheetah-v5 (zoo presets), DQN ALE/Pong-v5 (Nature CNN,
batch 32, train_freq 4). The hyper-parameters and run functions are those of
offpolicy_vs_sb3.py, dqn_vs_sb3.py and ppo_vs_sb3.py, imported, not copied.

Per row the libraries alternate, tdrl, SB3, tdrl, SB3 (`--repeats 2`, seeds 0, 1, ...), in this
one process with one intra-op thread (torch.set_num_threads(1), OMP_NUM_THREADS=1), so a
neighbour's load on a shared CPU hits both alike. Measured per run: env steps per second after
learning starts, per CPU-second of this process and per wall-clock second:

- DDPG, TD3, SAC, DQN: from `learning_starts` (tdrl: its metrics.csv row at that step; SB3: the
  rollout that starts there) to the end of training, so the random warm-up is not counted;
- PPO (no warm-up): from the first logged update (tdrl's row at `log_every`; SB3: the first
  rollout that starts at or after that step) to the end, so set-up and first-call costs are not.

The ratio of a row is median(tdrl) / median(SB3); its headline is the CPU-time ratio, which a
shared machine's other jobs barely move (the wall-clock one is printed beside it). The target
is 3× (4× on Pong). `--record` writes benchmarks/results/speed/<row>.json with both ratios, the
steps/s of every run, the earlier figures for the row ("before": a reference measurement and
the previously published record, each with its CPU) and the CPU, date and commit of this one.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before torch is imported: one OpenMP thread

import argparse
import csv
import importlib
import shutil
import statistics
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import torch

import dqn_vs_sb3 as dqn_bench
import offpolicy_vs_sb3 as offpolicy_bench
import ppo_vs_sb3 as ppo_bench
import tdrl
from records import RESULTS_DIR, command_line, cpu_name, load_records, write_record
from tdrl.utils import cpu_supports_bf16

LEARNING_STARTS = 1_000  # offpolicy_vs_sb3.py's default warm-up for DDPG, TD3, SAC
XEON = "Intel Xeon with AVX-512 and AMX (2 vCPUs)"


class Speed(NamedTuple):
    """One run's env steps per second after learning starts."""

    cpu_sps: float  # per CPU-second of this process
    wall_sps: float  # per wall-clock second


@dataclass(frozen=True)
class Reference:
    """An earlier side-by-side figure for a row, measured elsewhere (not by this script)."""

    ratio: float
    tdrl_sps: float
    sb3_sps: float
    cpu: str
    note: str


@dataclass(frozen=True)
class Row:
    name: str  # the record's name: benchmarks/results/speed/<name>.json
    title: str
    steps: int  # env steps of one run at --steps-scale 1
    tdrl: Callable[[int, int, Path], Speed]  # (steps, seed, scratch dir) -> speed
    sb3: Callable[[int, int], Speed]  # (steps, seed) -> speed
    target: float = 3.0
    reference: Reference | None = None
    published: str | None = None  # id of the earlier record of this comparison
    warmup: int = 0  # env steps before learning starts that --steps-scale leaves alone
    minimum: int = 0  # fewest env steps that still time a steady stretch
    multiple: int = 1  # steps are rounded up to a multiple of this

    def scaled(self, scale: float) -> int:
        """The warm-up plus `scale` times the timed steps."""
        steps = max(self.warmup + round((self.steps - self.warmup) * scale), self.minimum)
        return -(-steps // self.multiple) * self.multiple



@contextmanager
def sb3_clock(algo: type, start: int) -> Iterator[dict[str, float]]:
    """While active, `algo.learn` notes both clocks when the first rollout at or after env step
    `start` begins (after the updates before it) and when `learn` returns."""
    from stable_baselines3.common.callbacks import BaseCallback

    marks: dict[str, float] = {}

    class Mark(BaseCallback):
        def _on_rollout_start(self) -> None:
            if "step0" not in marks and self.num_timesteps >= start:
                marks.update(step0=self.num_timesteps, wall0=time.perf_counter(),
                             cpu0=time.process_time())

        def _on_step(self) -> bool:
            return True

    original = algo.learn

    def learn(self: Any, *args: Any, callback: Any = None, **kwargs: Any) -> Any:
        out = original(self, *args, callback=Mark() if callback is None else [callback, Mark()],
                       **kwargs)
        marks.update(step1=self.num_timesteps, wall1=time.perf_counter(), cpu1=time.process_time())
        return out

    algo.learn = learn
    try:
        yield marks
    finally:
        algo.learn = original


def sb3_speed(marks: dict[str, float]) -> Speed:
    n = marks["step1"] - marks["step0"]
    return Speed(n / (marks["cpu1"] - marks["cpu0"]), n / (marks["wall1"] - marks["wall0"]))


@contextmanager
def tdrl_log() -> Iterator[list[dict[str, str]]]:
    """While active, `tdrl.train` keeps each run's metrics.csv rows (its run dir may be a
    temporary one that is gone when the run function returns)."""
    rows: list[dict[str, str]] = []
    original = tdrl.train

    def train(*args: Any, **kwargs: Any) -> Any:
        result = original(*args, **kwargs)
        with (Path(result.run_dir) / "metrics.csv").open() as f:
            rows.extend(r for r in csv.DictReader(f) if r.get("charts/process_time"))
        return result

    tdrl.train = train
    try:
        yield rows
    finally:
        tdrl.train = original


def tdrl_speed(rows: list[dict[str, str]]) -> Speed:
    """From the first logged row to the last."""
    first, last = rows[0], rows[-1]
    n = int(last["step"]) - int(first["step"])
    return Speed(n / (float(last["charts/process_time"]) - float(first["charts/process_time"])),
                 n / (float(last["wall_time"]) - float(first["wall_time"])))



def offpolicy_row(algo: str, env: str, **kw: Any) -> Row:
    def ours(steps: int, seed: int, root: Path) -> Speed:
        hp = offpolicy_bench.matched(algo, steps, LEARNING_STARTS)
        return Speed(*offpolicy_bench.run_tdrl(algo, env, hp, seed, root)[:2])

    def theirs(steps: int, seed: int) -> Speed:
        hp = offpolicy_bench.matched(algo, steps, LEARNING_STARTS)
        return Speed(*offpolicy_bench.run_sb3(algo, env, hp, seed)[:2])

    short = env.split("-")[0].lower()
    return Row(f"{algo}_{short}", f"{algo.upper()} {env}, 256×256, batch 256", 6_000, ours, theirs,
               published=f"offpolicy/speed_vs_sb3_{short}_{algo}", warmup=LEARNING_STARTS,
               minimum=LEARNING_STARTS + 200, multiple=100, **kw)


def dqn_cartpole() -> Row:
    def ours(steps: int, seed: int, root: Path) -> Speed:
        hp = dqn_bench.TDRL_CARTPOLE | {"total_steps": steps}
        return Speed(*offpolicy_bench.run_tdrl("dqn", "CartPole-v1", hp, seed, root)[:2])

    def theirs(steps: int, seed: int) -> Speed:
        from stable_baselines3 import DQN

        with sb3_clock(DQN, dqn_bench.SB3_CARTPOLE["learning_starts"]) as marks:
            dqn_bench.run_sb3("CartPole-v1", steps, seed, dqn_bench.SB3_CARTPOLE, 0, atari=False)
        return sb3_speed(marks)

    return Row("dqn_cartpole", "DQN CartPole-v1, zoo settings", 50_000, ours, theirs,
               reference=Reference(2.21, 1_526, 691, XEON, "medians of 2 runs, SB3 2.9"),
               published="dqn/cartpole_speed_vs_sb3", warmup=dqn_bench.SB3_CARTPOLE["learning_starts"],
               minimum=1_000 + 4 * 256, multiple=100)


def dqn_pong() -> Row:
    def ours(steps: int, seed: int, root: Path) -> Speed:
        hp = dqn_bench.pong_settings(steps)[1] | {"total_steps": steps}
        return Speed(*offpolicy_bench.run_tdrl("dqn", "ALE/Pong-v5", hp, seed, root)[:2])

    def theirs(steps: int, seed: int) -> Speed:
        from stable_baselines3 import DQN

        params = dqn_bench.pong_settings(steps)[0]
        with sb3_clock(DQN, params["learning_starts"]) as marks:
            dqn_bench.run_sb3("ALE/Pong-v5", steps, seed, params, 0, atari=True)
        return sb3_speed(marks)

    # learning starts at steps // 4 (so the warm-up scales too): a multiple of 400 puts it on
    # one of tdrl's log rows
    return Row("dqn_pong", "DQN ALE/Pong-v5, Nature CNN, batch 32, train_freq 4", 20_000, ours,
               theirs, target=4.0,
               reference=Reference(1.20, 75, 62, XEON, "medians of 2 runs, SB3 2.9"),
               published="dqn/pong_speed_vs_sb3", minimum=2_000, multiple=400)


def ppo_row(env: str, steps: int) -> Row:
    log_every = tdrl.api.resolve_config("ppo", env).log_every

    def ours(steps: int, seed: int, root: Path) -> Speed:
        with tdrl_log() as rows:
            ppo_bench.tdrl_run(env, steps, seed, 0)
        return tdrl_speed(rows)

    def theirs(steps: int, seed: int) -> Speed:
        from stable_baselines3 import PPO

        with sb3_clock(PPO, log_every) as marks:
            ppo_bench.sb3_run(env, steps, seed, 0)
        return sb3_speed(marks)

    short = env.split("-")[0].lower()
    return Row(f"ppo_{short}", f"PPO {env}, zoo preset", steps, ours, theirs,
               published=f"pg/ppo_speed_vs_sb3_{short}", minimum=3 * log_every)


def all_rows() -> list[Row]:
    sac_pendulum = Reference(2.35, 163, 69, XEON, "tdrl with bf16 products (precision auto), "
                             "medians of 2 runs, SB3 2.9")
    td3_cheetah = Reference(1.95, 207, 106, XEON, "medians of 2 runs, SB3 2.9")
    return [offpolicy_row("ddpg", "Pendulum-v1"), offpolicy_row("td3", "Pendulum-v1"),
            offpolicy_row("sac", "Pendulum-v1", reference=sac_pendulum),
            offpolicy_row("ddpg", "HalfCheetah-v5"),
            offpolicy_row("td3", "HalfCheetah-v5", reference=td3_cheetah),
            offpolicy_row("sac", "HalfCheetah-v5"), dqn_cartpole(),
            ppo_row("CartPole-v1", 100_000), ppo_row("HalfCheetah-v5", 20_000), dqn_pong()]



def uncommitted_src() -> list[str]:
    """Files under src/ that differ from the commit (so a record says what code it timed)."""
    try:
        out = subprocess.run(["git", "status", "--porcelain", "--", "src"], capture_output=True,
                             text=True, cwd=RESULTS_DIR.parent.parent, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return []
    return sorted(line[3:] for line in out.splitlines())


def before(row: Row, published: dict[str, Any] | None) -> str:
    if row.reference is not None:
        return f"{row.reference.ratio:.2f}× ({row.reference.cpu})"
    if published is not None:
        return f"{published['value']:.2f}× ({published['cpu']}, {published['date']})"
    return "—"


def run_row(row: Row, steps: int, repeats: int, scratch: Path) -> dict[str, Any]:
    ours: list[Speed] = []
    theirs: list[Speed] = []
    t0 = time.perf_counter()
    for seed in range(repeats):
        root = scratch / f"{row.name}-{seed}"
        root.mkdir(parents=True)
        ours.append(row.tdrl(steps, seed, root))
        shutil.rmtree(root, ignore_errors=True)  # a Pong checkpoint holds its replay buffer
        print(f"  {row.name} seed {seed} tdrl: {ours[-1].cpu_sps:,.0f} steps/CPU-s, "
              f"{ours[-1].wall_sps:,.0f} steps/s", flush=True)
        theirs.append(row.sb3(steps, seed))
        print(f"  {row.name} seed {seed} SB3:  {theirs[-1].cpu_sps:,.0f} steps/CPU-s, "
              f"{theirs[-1].wall_sps:,.0f} steps/s", flush=True)
    med = {f"{lib}_{k}": statistics.median(getattr(s, k) for s in runs)
           for lib, runs in (("tdrl", ours), ("sb3", theirs)) for k in Speed._fields}
    return med | {"ratio_cpu": med["tdrl_cpu_sps"] / med["sb3_cpu_sps"],
                  "ratio_wall": med["tdrl_wall_sps"] / med["sb3_wall_sps"],
                  "runs": {"tdrl": [s._asdict() for s in ours], "sb3": [s._asdict() for s in theirs]},
                  "wall_s": time.perf_counter() - t0, "steps": steps}


def table(results: list[tuple[Row, dict[str, Any]]], published: dict[str, dict[str, Any]]) -> str:
    lines = ["| row | tdrl steps/s (per CPU-s) | SB3 steps/s (per CPU-s) | ratio CPU | ratio wall "
             "| target | met | before |", "|---|---|---|---|---|---|---|---|"]
    for row, r in results:
        lines.append(
            f"| {row.title} | {r['tdrl_wall_sps']:,.0f} ({r['tdrl_cpu_sps']:,.0f}) "
            f"| {r['sb3_wall_sps']:,.0f} ({r['sb3_cpu_sps']:,.0f}) | **{r['ratio_cpu']:.2f}×** "
            f"| {r['ratio_wall']:.2f}× | {row.target:g}× | {'yes' if r['ratio_cpu'] >= row.target else 'no'} "
            f"| {before(row, published.get(row.published or ''))} |")
    return "\n".join(lines)


def record(row: Row, r: dict[str, Any], repeats: int, published: dict[str, Any] | None,
           src: list[str]) -> Path:
    earlier = f"; before {row.reference.ratio:.2f}× on {row.reference.cpu}" if row.reference else (
        f"; before {published['value']:.2f}× on {published['cpu']}" if published else "")
    extra: dict[str, Any] = {
        "ratio_wall": round(r["ratio_wall"], 2), "target": row.target,
        "met": r["ratio_cpu"] >= row.target, "steps": r["steps"], "repeats": repeats,
        "tdrl_cpu_sps": round(r["tdrl_cpu_sps"], 1), "sb3_cpu_sps": round(r["sb3_cpu_sps"], 1),
        "tdrl_wall_sps": round(r["tdrl_wall_sps"], 1), "sb3_wall_sps": round(r["sb3_wall_sps"], 1),
        "runs": {lib: [{k: round(v, 1) for k, v in s.items()} for s in runs]
                 for lib, runs in r["runs"].items()},
        "tdrl_products": "bf16" if cpu_supports_bf16() else "fp32",
        "sb3": importlib.import_module("stable_baselines3").__version__}
    if row.reference is not None:
        ref = row.reference
        extra["reference"] = {"ratio": ref.ratio, "tdrl_sps": ref.tdrl_sps, "sb3_sps": ref.sb3_sps,
                              "cpu": ref.cpu, "note": ref.note}
    if published is not None:
        extra["published"] = {k: published[k] for k in ("id", "value", "metric", "cpu", "date",
                                                        "commit")}
    if src:
        extra["src_uncommitted"] = src
    return write_record(
        "speed", row.name, title=f"{row.title} (target {row.target:g}×{earlier})",
        metric=f"speed ratio tdrl / SB3 (env steps per CPU-second after learning starts, "
               f"medians of {repeats})",
        value=round(r["ratio_cpu"], 2), seeds=list(range(repeats)), command=command_line(),
        wall_s=round(r["wall_s"], 1), extra=extra)


def main() -> None:
    rows = {row.name: row for row in all_rows()}
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--rows", nargs="+", choices=list(rows), default=list(rows),
                   help="which rows to run (default: all)")
    p.add_argument("--repeats", type=int, default=2,
                   help="runs per library and row, alternating tdrl, SB3 (seeds 0, 1, ...)")
    p.add_argument("--steps-scale", type=float, default=1.0,
                   help="multiply every row's env steps after learning starts (DDPG, TD3, SAC "
                        "and DQN CartPole keep their warm-up; each row keeps a minimum)")
    p.add_argument("--record", action="store_true",
                   help="write benchmarks/results/speed/<row>.json per row")
    p.add_argument("--scratch", type=Path, default=None, help="run dirs go here (default: a temp dir)")
    ns = p.parse_args()
    if ns.repeats < 1 or ns.steps_scale <= 0:
        p.error("--repeats must be ≥ 1 and --steps-scale > 0")
    torch.set_num_threads(1)
    # one-time imports are no library's steps/s (ppo_vs_sb3.py does the same)
    torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))])
    importlib.import_module("stable_baselines3")
    importlib.import_module("torch.utils.tensorboard")
    published = {r["id"]: r for r in load_records()}
    src = uncommitted_src()
    print(f"CPU: {cpu_name()}; torch {torch.__version__}, "
          f"{torch.get_num_threads()} intra-op thread, OMP_NUM_THREADS="
          f"{os.environ.get('OMP_NUM_THREADS')}; SB3 "
          f"{importlib.import_module('stable_baselines3').__version__}; tdrl matrix products "
          f"{'bf16' if cpu_supports_bf16() else 'fp32'} (precision auto)", flush=True)
    if src:
        print(f"note: src/ differs from the commit in {', '.join(src)}", flush=True)
    scratch = ns.scratch or Path(tempfile.mkdtemp(prefix="tdrl-speed-"))
    scratch.mkdir(parents=True, exist_ok=True)
    results: list[tuple[Row, dict[str, Any]]] = []
    t0 = time.perf_counter()
    try:
        for name in ns.rows:
            row = rows[name]
            steps = row.scaled(ns.steps_scale)
            print(f"{row.title}: {steps:,} env steps per run", flush=True)
            r = run_row(row, steps, ns.repeats, scratch)
            results.append((row, r))
            print(f"  ratio {r['ratio_cpu']:.2f}× per CPU-second, {r['ratio_wall']:.2f}× wall "
                  f"({r['wall_s']:.0f} s)", flush=True)
            if ns.record:
                print("  wrote", record(row, r, ns.repeats, published.get(row.published or ""), src))
    finally:
        if ns.scratch is None:
            shutil.rmtree(scratch, ignore_errors=True)
    print(f"\n{cpu_name()}, torch {torch.__version__}, one thread each, steps ×{ns.steps_scale:g}, "
          f"medians of {ns.repeats}; total wall time {time.perf_counter() - t0:.0f} s\n")
    print(table(results, published))


if __name__ == "__main__":
    main()
