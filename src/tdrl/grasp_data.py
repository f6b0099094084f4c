"""GA-DDPG's roll-outs: one episode of the grasp env driven by the expert or by a policy (with
DART noise, DAgger labels and hindsight goals), stored through `tdrl.replay.grasp`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from tdrl.envs.grasp import geometry as geo
from tdrl.envs.grasp.expert import DartNoise, GraspExpert, LabelKind
from tdrl.replay.grasp import Episode, hindsight_goals


def rollout(env: Any, expert: GraspExpert | None, seed: int, rng: np.random.Generator,
            policy: Callable[[dict[str, np.ndarray]], np.ndarray] | None,
            dart: DartNoise, label: bool, hindsight: bool,
            dagger_label: LabelKind = "expert") -> Episode:
    """Run one episode. ``policy=None``: the expert drives (its label DART-perturbed before
    execution); else the learner drives and, if ``label``, the expert labels its states (DAgger)
    with ``dagger_label`` (`GraspExpert.label_pose`). Steps left without an expert goal get the
    hindsight goal when the episode succeeded. ``expert=None`` (a learner without labels) is
    never asked anything."""
    if expert is None and (policy is None or label):
        raise ValueError("without an expert, a policy drives and nothing is labelled")
    raw = env.unwrapped
    cfg = raw.config
    obs, _ = env.reset(seed=seed)
    ep = Episode(expert_driven=policy is None)
    done, info = False, {}
    while not done:
        pose = raw.ee_pose()
        a_star = goal = None
        if expert is not None and (policy is None or label):
            goal = expert.goal_pose()
            # the expert's own a*_t reuses the goal it already chose; a learner's state may get
            # the goal-directed label instead (the expert's drives stay its own)
            target = expert.target_pose(goal) if policy is None else expert.label_pose(
                goal, dagger_label)
            a_star = geo.delta_to_action(target, cfg.max_translation,
                                         raw.max_rotation).astype(np.float32)
        act = dart.perturb(a_star, rng) if policy is None else np.asarray(policy(obs), np.float32)
        ep.obs.append(obs)
        ep.act.append(act)
        ep.expert_act.append(a_star)
        ep.goal.append(goal)
        ep.ee_pose.append(pose)
        ep.final_pose = pose @ geo.action_to_delta(act, cfg.max_translation, raw.max_rotation)
        obs, rew, terminated, truncated, info = env.step(act)
        ep.rew.append(float(rew))
        done = terminated or truncated
    ep.final_obs = obs
    ep.success = bool(info.get("success", False))
    if hindsight and ep.success and any(g is None for g in ep.goal):
        relabel = hindsight_goals(np.array(ep.ee_pose), ep.final_pose)
        ep.goal = [g if g is not None else relabel[t] for t, g in enumerate(ep.goal)]
    return ep
