"""Open-loop vs closed-loop grasping of moving objects on `tdrl/PandaGrasp-v0`'s test split.

Runs each measurement as the exact `tdrl` command line that reproduces it and writes one JSON
record per measurement to ``benchmarks/results/grasp/<name>.json``:

    python benchmarks/grasp_handover.py                 # all of them, 200 episodes each
    python benchmarks/grasp_handover.py --only expert_handover_never --episodes 50

| name | what |
|---|---|
| expert_handover_never / _always | expert planning once at reset / every step, handover |
| expert_static_never / _always | the same on resting objects (motion=none) |
| ga_ddpg_handover | the shipped GA-DDPG policy, trained on resting objects, on moving ones |
| ga_ddpg_static | the shipped policy on resting objects (the default path) |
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
TDRL = str(Path(sys.executable).with_name("tdrl"))


def _expert(motion: str, replan: str, episodes: int, split: str = "test") -> list[str]:
    scenario = ["--env-kwargs", f"motion={motion}", "--replan", replan] if split == "test" else []
    return ["tdrl", "grasp", "expert", "--split", split, "--episodes", str(episodes), "--seed",
            "10000", *scenario, "--json"]


def _policy(motion: str, episodes: int, split: str = "test") -> list[str]:
    extra = ["--env-kwargs", f"motion={motion}"] if motion != "none" else []
    return ["tdrl", "eval", "pretrained/ga_ddpg", "--split", split, "--episodes", str(episodes),
            "--json", *extra]


def _policy_objects(split: str, episodes: int) -> list[str]:
    """The object of each of `tdrl eval`'s episodes (its reset seeds, resets only): the object
    is the first draw of a reset, so it does not depend on the policy."""
    from tdrl.envs.grasp.env import PandaGraspEnv
    from tdrl.evaluation import episode_seed

    env = PandaGraspEnv(split=split, num_points=16)
    try:
        return [env.reset(seed=episode_seed(0, i, stream=1))[1]["object"]
                for i in range(episodes)]
    finally:
        env.close()


MEASUREMENTS = {
    "expert_handover_never": ("Expert, open loop (replan never), handed-over objects, test split",
                              lambda n: _expert("handover", "never", n)),
    "expert_handover_always": ("Expert, closed loop (replan always), handed-over objects, test "
                               "split", lambda n: _expert("handover", "always", n)),
    "expert_static_never": ("Expert, open loop (replan never), resting objects, test split",
                            lambda n: _expert("none", "never", n)),
    "expert_static_always": ("Expert, closed loop (replan always), resting objects, test split",
                             lambda n: _expert("none", "always", n)),
    "ga_ddpg_handover": ("Shipped GA-DDPG policy (trained on resting objects), handed-over "
                         "objects, test split", lambda n: _policy("handover", n)),
    "ga_ddpg_static": ("Shipped GA-DDPG policy, resting objects, test split (default path)",
                       lambda n: _policy("none", n)),
    "expert_handover_fast_always": (
        "Expert, closed loop, objects handed over twice as fast (mean 5-10 cm/s), test split",
        lambda n: _expert("handover,handover_speed=[0.05,0.1]", "always", n)),
    "expert_handover_fast_never": (
        "Expert, open loop, objects handed over twice as fast (mean 5-10 cm/s), test split",
        lambda n: _expert("handover,handover_speed=[0.05,0.1]", "never", n)),
    "expert_shapes": ("Expert (default, closed loop), resting objects, shapes split, per object",
                      lambda n: _expert("none", "always", n, split="shapes")),
    "ga_ddpg_shapes": ("Shipped GA-DDPG policy, resting objects, shapes split, per object",
                       lambda n: _policy("none", n, split="shapes")),
}


def measure(name: str, episodes: int) -> Path:
    """Run one measurement and write its record."""
    title, command = MEASUREMENTS[name]
    argv = command(episodes)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    tick = time.perf_counter()
    done = subprocess.run([TDRL, *argv[1:]], cwd=ROOT, env=env, capture_output=True, text=True,
                          check=False)
    wall = time.perf_counter() - tick
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({done.returncode}): {done.stderr.strip()}")
    result = json.loads(done.stdout)
    p, n = float(result["success_rate"]), int(result["episodes"])
    extra = {"mean_steps": result.get("mean_steps", result.get("length_mean")),
             "successes": result["successes"]}
    split = argv[argv.index("--split") + 1]
    objects = result.get("objects") or _policy_objects(split, n)
    extra["per_object"] = {o: [sum(ok for ok, x in zip(result["successes"], objects, strict=True)
                                   if x == o), objects.count(o)] for o in sorted(set(objects))}
    seeds = [10000] if argv[1] == "grasp" else [0]
    extra["episode_seeds"] = ("reset(seed=10000 + i)" if argv[1] == "grasp" else
                              "tdrl.evaluation.episode_seed(0, i, stream=1)")
    path = write_record("grasp", name, title=title, metric="success_rate", value=p,
                        se=math.sqrt(p * (1 - p) / n), seeds=seeds, n_episodes=n,
                        command="OMP_NUM_THREADS=1 " + " ".join(argv), wall_s=round(wall, 1),
                        extra=extra)
    print(f"{name}: {100 * p:.1f}% ± {100 * math.sqrt(p * (1 - p) / n):.1f} ({n} episodes, "
          f"{wall:.0f} s) -> {path}", flush=True)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=sorted(MEASUREMENTS), help="run only these")
    parser.add_argument("--episodes", type=int, default=200, help="episodes per measurement")
    args = parser.parse_args()
    for name in args.only or MEASUREMENTS:
        measure(name, args.episodes)


if __name__ == "__main__":
    main()
