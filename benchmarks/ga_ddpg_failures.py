"""Where a grasping policy fails: a trained run and the expert on the same held-out episodes.

Plays `tdrl eval`'s evaluation episodes (the same reset seeds) once with the run's policy and
once with the privileged expert, then prints how often each succeeds, split by how the episode
ended: the depth trigger (object `close_depth` between the fingers) or the horizon T. Writes
the per-episode outcomes (success, length, object) to --out as JSON.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ga_ddpg_failures.py pretrained/ga_ddpg \
        --episodes 200 --out runs/failures.json
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path
from typing import Any

import numpy as np

from tdrl import api
from tdrl.config import load_yaml
from tdrl.envs.grasp.env import PandaGraspEnv
from tdrl.envs.grasp.expert import GraspExpert
from tdrl.evaluation import episode_seed


def play(env: PandaGraspEnv, act: Any, seed: int) -> dict[str, Any]:
    obs, _ = env.reset(seed=seed)
    done, length, info = False, 0, {}
    while not done:
        obs, _, terminated, truncated, info = env.step(act(obs))
        length += 1
        done = terminated or truncated
    return {"success": bool(info["success"]), "length": length, "object": info["object"]}


def summary(rows: list[dict[str, Any]], who: str, horizon: int) -> str:
    ok = np.array([r[who]["success"] for r in rows])
    at_t = np.array([r[who]["length"] >= horizon for r in rows])
    parts = [f"{who}: {ok.mean():.1%} of {len(rows)}"]
    for name, mask in (("depth trigger", ~at_t), ("horizon T", at_t)):
        if mask.any():
            parts.append(f"{name} {ok[mask].mean():.1%} of {int(mask.sum())}")
    return ", ".join(parts)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a ga_ddpg run directory (or pretrained/ga_ddpg)")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--split", default="test")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed, as `tdrl eval --seed`")
    p.add_argument("--out", type=Path, default=None)
    ns = p.parse_args()
    _, _, policy = api.load(ns.run)
    env_kwargs = dict(load_yaml(ns.run / "config.yaml").get("env_kwargs") or {})
    env_kwargs.pop("split", None)
    env = PandaGraspEnv(split=ns.split, **env_kwargs)
    expert = GraspExpert(env)
    rows = []
    for ep in range(ns.episodes):
        seed = episode_seed(ns.seed, ep, stream=1)
        rows.append({"episode": ep, "policy": play(env, policy, seed),
                     "expert": play(env, lambda _obs: expert.action(), seed)})
    env.close()
    horizon = env.config.horizon
    print(summary(rows, "policy", horizon))
    print(summary(rows, "expert", horizon))
    failed = collections.Counter(r["policy"]["object"] for r in rows if not r["policy"]["success"])
    at_t = sum(r["policy"]["length"] >= horizon for r in rows if not r["policy"]["success"])
    print(f"policy failures: {sum(failed.values())}, {at_t} of them at the horizon; "
          f"objects failed more than once: {[o for o, n in failed.items() if n > 1]}")
    if ns.out is not None:
        ns.out.parent.mkdir(parents=True, exist_ok=True)
        ns.out.write_text(json.dumps(rows))


if __name__ == "__main__":
    main()
