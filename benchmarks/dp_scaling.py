"""Q-iteration on grid worlds of 10² to 10⁶ states: time, peak memory and one Bellman sweep
against the memory-bandwidth bound of reading the sparse model once.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/dp_scaling.py --record   # 10², 80², 10⁴, 10⁶
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/dp_scaling.py --sides 10 100 --slip 0.1

For each side n (an n × n grid, goal at the default cell (3, 6), γ = 0.9, tol = 1e-10):

- `tdrl train q_iteration --env-kwargs n_rows=n,n_cols=n` end to end in a fresh process under
  /usr/bin/time -v: wall time and peak resident memory (model, sweeps, checkpoints, picture,
  greedy evaluation, and the ~0.4 GB that importing torch and matplotlib costs);
- in a second fresh process, the parts: building the model, solving, the best of 7 sweeps
  (a step of `q_iteration_sweeps`: `bellman_backup` plus the residual), the DP's own peak
  memory (tracemalloc: the NumPy arrays of building the model and solving) and the process's
  peak resident memory. Sweeps are timed in wall and in CPU time; the bound is compared with the
  CPU time, which leaves out the waits for a core that other processes cause on a shared machine;
- the bandwidth of this CPU: the best of 5 `np.copyto` of a 256 MB array (bytes read + written
  per second), so that `bandwidth_bound_s` = bytes of P_cont and r / bandwidth is the least a
  sweep can take when it reads the model once.

Writes benchmarks/results/tabular/dp_scaling_<states>[_slip].json (with --record).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import command_line, write_record

ROOT = Path(__file__).resolve().parent.parent
TDRL = ROOT / ".venv" / "bin" / "tdrl"


def parts(side: int, slip: float) -> dict[str, float]:
    """Model build, solve and one sweep in this (fresh) process; peak RSS at the end."""
    import resource
    import tracemalloc

    from tdrl.algos.tabular import q_iteration, q_iteration_sweeps
    from tdrl.envs import make_env
    from tdrl.envs.model import tabular_model

    tracemalloc.start()  # NumPy reports its arrays to tracemalloc: the DP's own peak
    start = time.perf_counter()
    env = make_env("tdrl/GridWorld-v0", n_rows=side, n_cols=side, slip=slip)
    env_s = time.perf_counter() - start
    start = time.perf_counter()
    model = tabular_model(env)
    model_s = time.perf_counter() - start
    start, cpu_start = time.perf_counter(), time.process_time()
    Q, residuals = q_iteration(model, 0.9, tol=1e-10)
    # CPU time too: on a shared machine the wall time includes waiting for a core
    solve_s, solve_cpu_s = time.perf_counter() - start, time.process_time() - cpu_start
    dp_peak_mb = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    # five more sweeps from Q*, each timed: the per-sweep cost of q_iteration_sweeps itself
    # (tol 0 never stops it; islice does)
    sweeps, sweeps_cpu, more = [], [], q_iteration_sweeps(model, 0.9, 0.0, Q)
    for _ in range(7):
        start, cpu_start = time.perf_counter(), time.process_time()
        next(more)
        sweeps.append(time.perf_counter() - start)
        sweeps_cpu.append(time.process_time() - cpu_start)
    return {"env_s": env_s, "model_build_s": model_s, "solve_s": solve_s, "solve_cpu_s": solve_cpu_s,
            "sweeps": len(residuals), "sweep_s": min(sweeps), "sweep_cpu_s": min(sweeps_cpu),
            "model_mb": model.nbytes / 1e6,
            "dp_peak_mb": dp_peak_mb,
            "peak_rss_mb_in_process": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def bandwidth_gbps(n_bytes: int = 256 * 2**20) -> float:
    src = np.ones(n_bytes // 8)
    dst = np.empty_like(src)
    np.copyto(dst, src)  # first touch of dst's pages outside the timing
    best = min(_timed(lambda: np.copyto(dst, src)) for _ in range(5))
    return 2 * src.nbytes / best / 1e9


def _timed(f) -> float:
    start = time.perf_counter()
    f()
    return time.perf_counter() - start


def cli_run(side: int, slip: float) -> tuple[float, float, str]:
    """Wall time and peak RSS (MB) of the CLI command, and the command as a user types it."""
    kwargs = f"n_rows={side},n_cols={side}" + (f",slip={slip}" if slip else "")
    with tempfile.TemporaryDirectory() as tmp:
        argv = [str(TDRL), "train", "q_iteration", "--env", "tdrl/GridWorld-v0", "--env-kwargs",
                kwargs, "--run-dir", str(Path(tmp) / "run"), "--quiet"]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        start = time.perf_counter()
        proc = subprocess.run(["/usr/bin/time", "-v", *argv], capture_output=True, text=True,
                              env=env, check=False)
        wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed:\n{proc.stderr[-2000:]}")
    rss_kb = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr).group(1))
    return wall, rss_kb / 1024, f"tdrl train q_iteration --env tdrl/GridWorld-v0 --env-kwargs {kwargs}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sides", type=int, nargs="+", default=[10, 80, 100, 1000])
    parser.add_argument("--slip", type=float, default=0.0)
    parser.add_argument("--record", action="store_true", help="write the JSON records")
    parser.add_argument("--parts", type=int, help=argparse.SUPPRESS)  # child: one side's parts
    args = parser.parse_args()
    if args.parts is not None:
        print(json.dumps(parts(args.parts, args.slip)))
        return

    print(f"{'states':>9} {'CLI s':>7} {'CLI MB':>7} {'build s':>8} {'solve s':>8} {'cpu s':>6} "
          f"{'DP MB':>6} {'sweeps':>6} "
          f"{'sweep ms':>9} {'bound ms':>9} {'ratio':>6} {'model MB':>9} {'GB/s':>5}")
    for side in args.sides:
        wall, rss_mb, command = cli_run(side, args.slip)
        child = subprocess.run([sys.executable, __file__, "--parts", str(side), "--slip",
                                str(args.slip)], capture_output=True, text=True, check=True,
                               env={**os.environ, "OMP_NUM_THREADS": "1"})
        p = json.loads(child.stdout.strip().splitlines()[-1])
        bandwidth = bandwidth_gbps()  # next to each run: other processes share the memory bus
        bound_s = p["model_mb"] * 1e6 / (bandwidth * 1e9)
        states = side * side
        print(f"{states:>9,} {wall:>7.2f} {rss_mb:>7.0f} {p['model_build_s']:>8.3f} "
              f"{p['solve_s']:>8.3f} {p['solve_cpu_s']:>6.2f} {p['dp_peak_mb']:>6.0f} {p['sweeps']:>6} "
              f"{1e3 * p['sweep_cpu_s']:>9.2f} "
              f"{1e3 * bound_s:>9.2f} {p['sweep_cpu_s'] / bound_s:>6.1f} {p['model_mb']:>9.1f} "
              f"{bandwidth:>5.1f}")
        if args.record:
            name = f"dp_scaling_{states}" + ("_slip" if args.slip else "")
            slip_text = f", slip {args.slip:g}" if args.slip else ""
            write_record(
                "tabular", name,
                title=f"Q-iteration on a {side} × {side} grid world ({states:,} states{slip_text}), "
                      f"γ = 0.9, tol 1e-10",
                metric="build the model + solve, wall time (s)",
                value=round(p["model_build_s"] + p["solve_s"], 3),
                seeds=[0], command=command + f"; {command_line()}", wall_s=round(wall, 2),
                extra={"states": states, "sweeps": p["sweeps"],
                       "cli_wall_s": round(wall, 2), "peak_rss_mb": round(rss_mb),  # the CLI's
                       "peak_rss_mb_in_process": round(p["peak_rss_mb_in_process"]),
                       "model_build_s": round(p["model_build_s"], 4),
                       "solve_s": round(p["solve_s"], 3),
                       "solve_cpu_s": round(p["solve_cpu_s"], 3), "sweep_s": round(p["sweep_s"], 5),
                       "sweep_cpu_s": round(p["sweep_cpu_s"], 5),
                       "model_mb": round(p["model_mb"], 2),
                       "dp_peak_mb": round(p["dp_peak_mb"], 1),
                       "bandwidth_gbps": round(bandwidth, 2),
                       "bandwidth_bound_s": round(bound_s, 5),
                       "sweep_over_bound": round(p["sweep_cpu_s"] / bound_s, 1),
                       "env_create_s": round(p["env_s"], 4), "slip": args.slip})


if __name__ == "__main__":
    main()
