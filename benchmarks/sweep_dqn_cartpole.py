"""DQN on CartPole-v1, 2 configs × 5 seeds through `tdrl sweep`, against the same 10 trials run
one after another with `tdrl train`; then `tdrl report` over the sweep.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sweep_dqn_cartpole.py --record

The two configs are the preset with `double=false` and with `double=true` (the preset's own
choice). The serial trials are trained with the same resolved configs, so their final
evaluations must equal the sweep's (checked and recorded as `extra.serial_equals_sweep`).
Writes benchmarks/results/sweep/dqn_cartpole_double.json with --record.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from records import command_line, write_record

REPO = Path(__file__).resolve().parent.parent


def tdrl(*args: str, quiet: bool = True) -> subprocess.CompletedProcess:
    """Run the tdrl CLI as a user would, in this interpreter's environment.

    Ray starts its workers 15 nice levels below the driver; RAY_worker_niceness=0 runs the
    sweep's trials at the serial runs' priority, so a busy machine does not tilt the timing."""
    env = {**os.environ, "RAY_worker_niceness": "0"}
    return subprocess.run([sys.executable, "-m", "tdrl", *args], check=True, text=True,
                          capture_output=quiet, env=env)


def final_eval(run_dir: Path) -> float:
    import csv

    with (run_dir / "metrics.csv").open() as f:
        values = [row["eval/return_mean"] for row in csv.DictReader(f) if row.get("eval/return_mean")]
    return float(values[-1])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--total-steps", type=int, default=10_000)
    p.add_argument("--seeds", default="0-4")
    p.add_argument("--work", type=Path, help="where sweep and serial runs go (default: a temp dir)")
    p.add_argument("--skip-serial", action="store_true", help="time only the sweep")
    p.add_argument("--record", action="store_true", help="write the JSON record")
    ns = p.parse_args()
    work = ns.work or Path(tempfile.mkdtemp(prefix="tdrl-sweep-bench-"))
    sweep_dir = work / "sweep"
    if sweep_dir.exists():
        shutil.rmtree(sweep_dir)
    sweep_args = ["sweep", "dqn", "--env", "CartPole-v1", "--seeds", ns.seeds, "--grid",
                  "double=false,true", "--total-steps", str(ns.total_steps), "--out", str(sweep_dir)]
    load = {"before_sweep": os.getloadavg()[0]}
    t0 = time.perf_counter()
    tdrl(*sweep_args, quiet=False)
    sweep_wall = time.perf_counter() - t0
    load["after_sweep"] = os.getloadavg()[0]
    print(f"sweep: {sweep_wall:.1f} s wall", flush=True)

    spec = json.loads((sweep_dir / "sweep.json").read_text())
    serial_wall, equal = None, None
    if not ns.skip_serial:
        serial_dir = work / "serial"
        shutil.rmtree(serial_dir, ignore_errors=True)
        t0 = time.perf_counter()
        for trial in spec["trials"]:
            # the same flags a user would type for this one trial; the preset fills the rest
            tdrl("train", "dqn", "--env", trial["env"], "--seed", str(trial["seed"]),
                 "--double", str(trial["overrides"]["double"]).lower(),
                 "--total-steps", str(ns.total_steps), "--run-dir", str(serial_dir / trial["label"]),
                 "--quiet")
        serial_wall = time.perf_counter() - t0
        load["after_serial"] = os.getloadavg()[0]
        print(f"serial: {serial_wall:.1f} s wall", flush=True)
        equal = all(final_eval(serial_dir / t["label"]) == final_eval(sweep_dir / "runs" / t["label"])
                    for t in spec["trials"])

    figure = REPO / "benchmarks" / "results" / "sweep" / "dqn_cartpole_double.png"
    report = json.loads(tdrl("report", str(sweep_dir), "--json", "--out", str(figure)).stdout)
    table = tdrl("report", str(sweep_dir), "--out", str(figure)).stdout
    print(table)
    by_double = {c["overrides"]["double"]: c for c in report["configs"]}
    best = by_double[True]
    extra = {
        "configs": [{k: c[k] for k in ("overrides", "seeds", "final", "best", "final_mean", "final_se",
                                       "best_mean", "iqm", "iqm_ci")} for c in report["configs"]],
        "probability_of_improvement": report["probability_of_improvement"],
        "sweep_wall_s": round(sweep_wall, 1),
        "serial_wall_s": None if serial_wall is None else round(serial_wall, 1),
        "speedup": None if serial_wall is None else round(serial_wall / sweep_wall, 2),
        "serial_equals_sweep": equal,
        "cpus": os.cpu_count(),
        # 1-minute load averages: above the core count, other work shared the CPUs
        "load_average_1min": {k: round(v, 2) for k, v in load.items()},
        "total_steps": ns.total_steps,
        "figure": str(figure.relative_to(REPO)),
        "report_table": table.strip().splitlines(),
    }
    print(json.dumps({k: extra[k] for k in ("sweep_wall_s", "serial_wall_s", "speedup",
                                            "serial_equals_sweep")}))
    if ns.record:
        path = write_record(
            "sweep", "dqn_cartpole_double",
            title=f"DQN CartPole-v1, double=false vs true, {len(spec['seeds'])} seeds, "
                  f"{ns.total_steps} steps, through tdrl sweep",
            metric="final eval/return_mean of double=true (mean over seeds)",
            value=best["final_mean"], se=best["final_se"], seeds=spec["seeds"],
            n_episodes=spec["trials"][0]["config"]["eval_episodes"],
            command=command_line(), wall_s=round(sweep_wall, 1), extra=extra)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
