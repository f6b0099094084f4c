"""Kill runs with SIGKILL at random times, resume them to the end, and compare with uninterrupted
runs tensor by tensor.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/soak.py --kills 8 --record     # ≥ 50 kills in all

For every algorithm family below, one uninterrupted run is the reference. A second run of the
same command is killed with `kill -9` after a random delay (the first kill of each run lands
before its first checkpoint, the others anywhere, checkpoint writes included: checkpoints are
frequent), then `tdrl train --resume` is started again and killed again, `--kills` times, and
finally resumed to the end. Reported: kills, resumes, how many kills hit a checkpoint write (a
`*.tmp` was left), runs whose final checkpoint equals the reference in every tensor and value,
and any traceback printed by any process (the goal: none).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

FAMILIES: dict[str, list[str]] = {
    "q_learning": ["q_learning", "--env", "tdrl/GridWorld-v0", "--total-steps", "60000",
                   "--checkpoint-every", "2000", "--eval-episodes", "0"],
    "dqn": ["dqn", "--env", "CartPole-v1", "--total-steps", "12000", "--learning-starts", "500",
            "--checkpoint-every", "250", "--eval-every", "2000", "--eval-episodes", "2"],
    "sac": ["sac", "--env", "Pendulum-v1", "--total-steps", "1500", "--learning-starts", "200",
            "--actor-hidden", "32,32", "--critic-hidden", "32,32", "--checkpoint-every", "100",
            "--eval-episodes", "0", "--buffer-size", "5000", "--batch-size", "64"],
    "td3": ["td3", "--env", "Pendulum-v1", "--total-steps", "1500", "--learning-starts", "200",
            "--actor-hidden", "32,32", "--critic-hidden", "32,32", "--checkpoint-every", "100",
            "--eval-episodes", "0", "--buffer-size", "5000", "--batch-size", "64"],
    "ddpg": ["ddpg", "--env", "Pendulum-v1", "--total-steps", "3000", "--learning-starts", "200",
             "--actor-hidden", "32,32", "--critic-hidden", "32,32", "--checkpoint-every", "100",
             "--eval-episodes", "0", "--buffer-size", "5000", "--batch-size", "64"],
    "ppo": ["ppo", "--env", "CartPole-v1", "--total-steps", "24576", "--num-envs", "1",
            "--n-steps", "256",
            "--checkpoint-every", "512", "--eval-episodes", "0", "--normalize-obs", "true"],
    "vpg": ["vpg", "--env", "CartPole-v1", "--total-steps", "12000", "--num-envs", "1",
            "--n-steps", "250", "--checkpoint-every", "500", "--eval-episodes", "0"],
}


def tdrl_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "tdrl", "train", *args, "--quiet"]


def run_to_end(cmd: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)


def final_state(run_dir: Path) -> dict[str, Any]:
    from tdrl import checkpoint

    path = checkpoint.latest_checkpoint(run_dir / "checkpoints")
    assert path is not None, f"{run_dir} has no checkpoint"
    payload = checkpoint.load(path)
    return {"step": payload["step"], "state": payload["state"]}


def differences(a: Any, b: Any, path: str = "") -> list[str]:
    """Key paths where two checkpoint payloads differ (tensors bit for bit)."""
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        same = isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and \
            a.shape == b.shape and a.dtype == b.dtype and torch.equal(a, b)
        return [] if same else [path]
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}/{k}" for k in set(a) ^ set(b)]
        for k in set(a) & set(b):
            out += differences(a[k], b[k], f"{path}/{k}")
        return out
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True))
                for d in differences(x, y, f"{path}[{i}]")]
    return [] if a == b else [path]


def soak(family: str, kills: int, root: Path, rng: random.Random,
         max_delay: float | None = None) -> dict[str, Any]:
    """Reference run, then a run killed `kills` times and resumed; the comparison."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    args = FAMILIES[family]
    ref_dir, victim = root / f"{family}-ref", root / f"{family}-killed"
    t0 = time.perf_counter()
    ref = run_to_end(tdrl_command(*args, "--run-dir", str(ref_dir)), env)
    ref_s = time.perf_counter() - t0
    outputs = [ref.stderr + ref.stdout]
    n_kills = n_resumes = in_write = before_first = 0
    for k in range(kills):
        if (victim / "config.yaml").exists():
            cmd, n_resumes = tdrl_command("--resume", str(victim)), n_resumes + 1
        else:  # killed before it wrote its config: start it again
            cmd = tdrl_command(*args, "--run-dir", str(victim))
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env)
        # the first kill lands early (before the first checkpoint), the others anywhere
        # within half a run's length, so that most kills land before it could finish
        longest = max_delay if max_delay is not None else 0.5 * ref_s
        delay = rng.uniform(0.5, 3.0) if k == 0 else rng.uniform(1.0, max(2.0, longest))
        time.sleep(delay)
        had_ckpt = any((victim / "checkpoints").glob("step_*.pt"))
        proc.send_signal(signal.SIGKILL)
        out, err = proc.communicate()
        outputs.append(err + out)
        if proc.returncode == -signal.SIGKILL:
            n_kills += 1
            before_first += not had_ckpt
            in_write += any((victim / "checkpoints").glob("*.tmp"))
        else:  # it finished before the kill
            break
    last = run_to_end(tdrl_command("--resume", str(victim)) if (victim / "config.yaml").exists()
                      else tdrl_command(*args, "--run-dir", str(victim)), env)
    n_resumes += 1
    outputs.append(last.stderr + last.stdout)
    diff = differences(final_state(ref_dir), final_state(victim)) \
        if last.returncode == 0 and ref.returncode == 0 else ["(a run failed)"]
    return {"family": family, "kills": n_kills, "resumes": n_resumes,
            "kills_before_first_checkpoint": before_first, "kills_during_a_write": in_write,
            "identical": not diff, "differences": diff[:5],
            "tracebacks": sum("Traceback" in o for o in outputs), "reference_s": round(ref_s, 1),
            "exit_codes": [ref.returncode, last.returncode]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--families", nargs="+", choices=list(FAMILIES), default=list(FAMILIES))
    parser.add_argument("--kills", type=int, default=8, help="kills per family")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-delay", type=float, default=None,
                        help="longest wait (s) before a kill (default: half the reference run)")
    parser.add_argument("--record", action="store_true", help="write benchmarks/results/soak")
    args = parser.parse_args()
    rng = random.Random(args.seed)
    rows = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for family in args.families:
            row = soak(family, args.kills, Path(tmp), rng, args.max_delay)
            rows.append(row)
            print(json.dumps(row), flush=True)
    total = {k: sum(r[k] for r in rows) for k in ("kills", "resumes", "tracebacks",
                                                  "kills_before_first_checkpoint",
                                                  "kills_during_a_write")}
    identical = sum(r["identical"] for r in rows)
    print(f"{total['kills']} kills, {total['resumes']} resumes, {identical}/{len(rows)} runs "
          f"identical to their uninterrupted twin, {total['tracebacks']} tracebacks")
    if args.record:
        from records import command_line, write_record

        write_record("soak", "kill9_resume", title="kill -9 at random times, resumed to the end",
                     metric="runs identical to the uninterrupted run", value=identical,
                     seeds=[args.seed], command=command_line(),
                     wall_s=round(time.perf_counter() - t0, 1),
                     extra={**total, "runs": len(rows), "per_family": rows})


if __name__ == "__main__":
    main()
