"""Demonstrations with any env options and expert config (moving objects, the user's objects,
the open-loop expert): `collect.collect_demonstrations`'s serial loop with ``env_kwargs`` and an
`ExpertConfig`, returning the same `tdrl-grasp-demos-v1` arrays.

Kept apart from `collect.py` only while that module's parallel collection is being reworked;
once `collect_demonstrations` takes ``env_kwargs`` and ``expert`` this module can go.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tdrl.envs.grasp.collect import dataset_arrays
from tdrl.envs.grasp.expert import DartNoise, ExpertConfig, GraspExpert


def collect_with_options(episodes: int, split: str, seed: int, noise: float,
                         env_kwargs: dict[str, Any], expert: ExpertConfig,
                         progress: bool = True) -> dict[str, np.ndarray]:
    """Roll out the expert ``episodes`` times (episode i: reset(seed=seed + i)) on
    ``PandaGraspEnv(split=split, **env_kwargs)`` and stack the steps."""
    from tdrl.envs.grasp.env import PandaGraspEnv
    from tdrl.grasp_data import rollout
    from tdrl.logger import Progress
    from tdrl.replay.grasp import GraspReplay

    env = PandaGraspEnv(split=split, **env_kwargs)
    cfg = env.config
    planner, dart = GraspExpert(env, expert), DartNoise(sigma=noise)
    rng = np.random.default_rng(seed)
    replay = GraspReplay(episodes * (cfg.horizon + 1), cfg.num_points, cfg.include_gripper_points,
                         seed)
    starts, lengths, successes = [], [], []
    bar = Progress(episodes, f"collect {env_kwargs.get('objects') or split}", enabled=progress)
    try:
        for i in range(episodes):
            starts.append(len(replay))
            ep = rollout(env, planner, seed + i, rng, None, dart, label=True, hindsight=False)
            replay.add_episode(ep)
            lengths.append(len(ep))
            successes.append(ep.success)
            bar.update(i + 1, success=float(np.mean(successes)))
    finally:
        bar.close()
        env.close()
    return dataset_arrays(replay, starts, lengths, successes, seed)
