"""Where a grasping policy fails: a trained run and the expert on the same held-out episodes.

Runs `tdrl eval`'s evaluation episodes (`evaluate_policy`, the same reset seeds) once with the
run's policy and once with the privileged expert, then prints how often each succeeds, split by
how the episode ended: the depth trigger (object `close_depth` between the fingers) or the
horizon T, and by how far the expert's first goal (at the reset) is turned from the start pose.
Writes the per-episode outcomes (object, success, length) to --out as JSON.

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
from tdrl.envs.grasp import geometry as geo
from tdrl.envs.grasp.env import PandaGraspEnv
from tdrl.envs.grasp.expert import ExpertConfig, GraspExpert
from tdrl.evaluation import episode_seed, evaluate_policy


def summary(who: str, result: dict[str, Any], horizon: int) -> str:
    ok, at_t = np.array(result["successes"]), np.array(result["lengths"]) >= horizon
    parts = [f"{who}: {ok.mean():.1%} of {len(ok)}"]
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
    run_cfg = load_yaml(ns.run / "config.yaml")
    env_kwargs = dict(run_cfg.get("env_kwargs") or {})
    # the expert the run learnt from (its goal set's approach tilts)
    expert_cfg = ExpertConfig(tilts_deg=tuple(run_cfg.get("expert_tilts_deg",
                                                          ExpertConfig.tilts_deg)))
    env_kwargs.pop("split", None)

    def make() -> PandaGraspEnv:
        return PandaGraspEnv(split=ns.split, **env_kwargs)

    learner = evaluate_policy(make(), policy, ns.episodes, seed=ns.seed)
    expert_env = make()
    expert = GraspExpert(expert_env, expert_cfg)
    by_expert = evaluate_policy(expert_env, lambda _obs: expert.action(), ns.episodes, ns.seed)
    env = make()  # each episode's object and the expert's first goal, from its reset alone
    planner = GraspExpert(env, expert_cfg)
    objects, turns = [], []
    for ep in range(ns.episodes):
        objects.append(env.reset(seed=episode_seed(ns.seed, ep, stream=1))[1]["object"])
        turns.append(float(np.degrees(geo.rotation_angle(planner.goal_pose()[:3, :3]))))
    env.close()
    horizon = env.config.horizon
    print(summary("policy", learner, horizon))
    print(summary("expert", by_expert, horizon))
    failed = [ep for ep, ok in enumerate(learner["successes"]) if not ok]
    at_t = sum(learner["lengths"][ep] >= horizon for ep in failed)
    repeats = [o for o, n in collections.Counter(objects[ep] for ep in failed).items() if n > 1]
    print(f"policy failures: {len(failed)}, {at_t} of them at the horizon; "
          f"objects failed more than once: {repeats}")
    # by how far the expert's first goal is turned from the start pose (its rotation angle)
    turn = np.array(turns)
    for lo, hi in ((0, 30), (30, 60), (60, 90), (90, 181)):
        m = (turn >= lo) & (turn < hi)
        if m.any():
            print(f"first goal turned {lo}-{min(hi, 180)}°: {int(m.sum())} episodes, policy "
                  f"{np.mean(np.array(learner['successes'])[m]):.1%}, expert "
                  f"{np.mean(np.array(by_expert['successes'])[m]):.1%}")
    if ns.out is not None:
        ns.out.parent.mkdir(parents=True, exist_ok=True)
        rows = [{"episode": ep, "object": objects[ep], "first_goal_turn_deg": turns[ep],
                 "policy_success": learner["successes"][ep], "policy_length": learner["lengths"][ep],
                 "expert_success": by_expert["successes"][ep],
                 "expert_length": by_expert["lengths"][ep]}
                for ep in range(ns.episodes)]
        ns.out.write_text(json.dumps(rows))


if __name__ == "__main__":
    main()
