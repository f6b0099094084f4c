"""A privileged grasp planner for `PandaGraspEnv`: demonstrations, DAgger and goal labels.

The expert reads the simulator (object pose and shape, robot joints), which the learner never
sees. Once per episode it ray-casts the object's surface and synthesises a goal *set* of
parallel-jaw grasps from many approach directions (top-down and tilted at several azimuths,
closing across the narrow or the wide side, both finger orders). At every call it takes the
grasp nearest to the current EE by control-point distance among those that are reachable (IK on
a kinematic twin, cached) and clear of the table, then steers straight at it: first to a
pre-grasp standoff on the approach axis, then along the axis into the grasp. Being a function
of the current state only, it labels any state (DAgger) in well under a millisecond once the
episode's grasp set exists.

Labels, matching GA-DDPG: the action a*_t realises ``T_ee⁻¹ T_target`` (clipped to the action
bounds); the goal g*_t = ``T_ee⁻¹ T_grasp`` is the chosen final grasp relative to the current
EE, a 4×4 matrix (`geometry.pose7_from_matrix` turns it into a 7-vector).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from tdrl.envs.grasp import geometry as geo
from tdrl.envs.grasp.env import PandaGraspEnv


@dataclass(frozen=True)
class ExpertConfig:
    """Tuning of the scripted grasp planner."""

    standoff: float = 0.08
    """Pre-grasp distance behind the grasp along the approach axis, metres."""
    grasp_depth: float = 0.03
    """How far the fingertips reach past the object's nearest surface, metres."""
    max_width: float = 0.07
    """Widest object slice accepted between the fingers (the Panda opens to 0.08 m)."""
    table_clearance: float = 0.005
    """Lowest height any part of the gripper may have at the grasp or pre-grasp, metres."""
    tilts_deg: tuple[float, ...] = (0.0, 25.0, 45.0)
    """Approach tilts from straight down; every tilt > 0 is tried at `azimuths` azimuths."""
    azimuths: int = 8
    """Number of approach azimuths per non-zero tilt."""
    max_close_tilt_deg: float = 8.0
    """Largest angle between the fingers' closing axis and the horizontal plane."""
    corridor_radius: float = 0.015
    """Lateral distance from the approach axis within which the EE heads into the grasp."""
    corridor_angle_deg: float = 10.0
    """Orientation error within which the EE heads into the grasp, degrees."""
    surface_rays: int = 400
    """Rays cast at the object to sample its surface (once per episode)."""

    def __post_init__(self) -> None:
        if not 0.0 < self.max_width < 0.08:
            raise ValueError(f"max_width={self.max_width} must lie in (0, 0.08) m")
        if self.standoff <= 0.0 or self.grasp_depth <= 0.0:
            raise ValueError("standoff and grasp_depth must be positive distances in metres")


@dataclass(frozen=True)
class DartNoise:
    """DART-style disturbances injected into the *executed* action of expert roll-outs (the
    recorded label stays the clean expert action), so demonstrations visit and recover from
    states off the expert's own path."""

    sigma: float = 0.0
    """Std of Gaussian noise added to every normalised action component."""
    push_prob: float = 0.0
    """Probability per step of replacing the action by a uniform random push."""

    def perturb(self, action: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The action to execute: ``action`` disturbed, clipped to [-1, 1]."""
        if self.push_prob > 0.0 and rng.random() < self.push_prob:
            return rng.uniform(-1.0, 1.0, action.shape).astype(np.float32)
        noisy = action + self.sigma * rng.normal(size=action.shape) if self.sigma else action
        return np.clip(noisy, -1.0, 1.0).astype(np.float32)


def _fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform unit vectors (n, 3)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _approach_directions(tilts_deg: tuple[float, ...], azimuths: int) -> np.ndarray:
    """Unit approach vectors (K, 3) pointing from the gripper towards the object."""
    dirs = []
    for tilt in np.deg2rad(tilts_deg):
        for phi in [0.0] if tilt == 0.0 else np.arange(azimuths) * 2 * np.pi / azimuths:
            dirs.append([np.sin(tilt) * np.cos(phi), np.sin(tilt) * np.sin(phi), -np.cos(tilt)])
    return np.array(dirs)


def synthesise_grasps(points: np.ndarray, approaches: np.ndarray, cfg: ExpertConfig,
                      table_z: float = 0.0) -> np.ndarray:
    """Parallel-jaw grasp poses (G, 4, 4) for a world-frame surface cloud ``points`` (M, 3).

    Per approach axis a: keep the slice of points within the finger depth of the nearest
    surface and close across its narrowest near-horizontal direction in the plane ⟂ a (or the
    perpendicular one) where the object fits between the fingers. The TCP goes `grasp_depth`
    past the surface (less for flat objects) at the slice's centre, backed off along a until
    the whole gripper clears the table; grasps left shallower than 8 mm are dropped. Each grasp
    also appears with the fingers swapped.
    """
    hull = geo.gripper_hull_points()
    grasps = []
    for a in approaches:
        u = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(a, u)
        depth = points @ a
        d_min = depth.min()
        reach = min(cfg.grasp_depth, 0.7 * (depth.max() - d_min))
        in_plane = points @ np.stack([u, v], axis=1)  # (M, 2)
        plane = in_plane[depth <= d_min + reach]  # the slice the fingers can wrap
        if len(plane) < 5:
            continue
        # Close across the slice's narrowest direction (a min-width search, unlike PCA, is
        # not fooled by square slices), or across the perpendicular one; only directions near
        # horizontal, as pads squeezing a resting object up-and-down slip out when lifting.
        angles = np.linspace(0.0, np.pi, 36, endpoint=False)
        dirs2d = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        max_rise = np.sin(np.deg2rad(cfg.max_close_tilt_deg))
        level = np.abs(dirs2d @ np.array([u[2], v[2]])) <= max_rise
        widths = np.where(level, np.ptp(plane @ dirs2d.T, axis=0), np.inf)
        best = int(np.argmin(widths))
        candidates = [dirs2d[best]]
        if level[(best + 18) % 36]:
            candidates.append(dirs2d[(best + 18) % 36])
        for close2d in candidates:
            side2d = np.array([-close2d[1], close2d[0]])
            along = plane @ close2d
            if np.ptp(along) > cfg.max_width:
                continue
            centre2d = close2d * (along.min() + along.max()) / 2 + side2d * np.mean(plane @ side2d)
            # The strip swept by the finger pads must hold the object all the way down, or the
            # fingers would pinch a mere corner of something too wide to grasp.
            strip = np.abs((in_plane - centre2d) @ side2d) < 0.015
            if np.ptp(in_plane[strip] @ close2d) > cfg.max_width:
                continue
            y_axis = close2d[0] * u + close2d[1] * v
            rot = np.column_stack([np.cross(y_axis, a), y_axis, a])
            tcp = centre2d[0] * u + centre2d[1] * v + (d_min + reach) * a
            # Back off along the approach until the lowest gripper corner clears the table.
            lowest = tcp[2] + (hull @ rot[2]).min()
            shortfall = table_z + cfg.table_clearance - lowest
            if shortfall > 0.0:
                backoff = shortfall / max(-a[2], 1e-6)
                if reach - backoff < 0.008:
                    continue
                tcp = tcp - backoff * a
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = rot, tcp
            flipped = pose.copy()
            flipped[:3, :2] *= -1.0  # rotated π about the approach axis
            grasps += [pose, flipped]
    return np.array(grasps).reshape(-1, 4, 4)


class GraspExpert:
    """Privileged expert for a `PandaGraspEnv` (pass the env, wrapped or not)."""

    def __init__(self, env: Any, config: ExpertConfig | None = None) -> None:
        self.env: PandaGraspEnv = env.unwrapped
        self.config = config or ExpertConfig()
        self._approaches = _approach_directions(self.config.tilts_deg, self.config.azimuths)
        self._episode = -1
        self._grasps_obj = np.zeros((0, 4, 4))  # candidate grasps in the object frame
        self._reach: dict[int, tuple[np.ndarray, bool]] = {}  # index -> (object pose, ok)
        self._pre = np.eye(4)
        self._pre[2, 3] = -self.config.standoff

    # ----- planning -----
    def _plan(self) -> None:
        """Sample the object's surface and synthesise its grasp set (once per episode)."""
        scene = self.env.scene
        t_world_obj = scene.object_pose()
        centre = scene.object_centre()
        lo, hi = scene.bullet.getAABB(scene.object)
        radius = 0.5 * float(np.linalg.norm(np.subtract(hi, lo))) + 0.02
        dirs = _fibonacci_sphere(self.config.surface_rays)
        dirs = dirs[dirs[:, 2] > -0.3]  # the table hides the underside
        hits = scene.bullet.rayTestBatch((centre + radius * dirs).tolist(),
                                         [centre.tolist()] * len(dirs))
        points = np.array([h[3] for h in hits if h[0] == scene.object]).reshape(-1, 3)
        grasps_world = synthesise_grasps(points, self._approaches, self.config)
        self._grasps_obj = geo.invert(t_world_obj) @ grasps_world
        self._reach = {}
        self._episode = self.env.episode

    def _reachable(self, index: int, grasp: np.ndarray, t_world_obj: np.ndarray) -> bool:
        """IK check of the grasp and its pre-grasp, cached until the object moves."""
        cached = self._reach.get(index)
        if cached is not None:
            old_pose, ok = cached
            moved = np.linalg.norm(old_pose[:3, 3] - t_world_obj[:3, 3]) > 0.01 or (
                geo.rotation_angle(old_pose[:3, :3].T @ t_world_obj[:3, :3]) > np.deg2rad(10))
            if not moved:
                return ok
        kin, seed = self.env.scene.kinematics, self.env.scene.arm_positions()
        ok = True
        for pose in (grasp @ self._pre, grasp):
            seed, pos_err, rot_err = kin.solve(pose, seed, passes=5)
            ok = ok and pos_err < 5e-3 and rot_err < np.deg2rad(3.0)
        self._reach[index] = (t_world_obj, ok)
        return ok

    def grasp_set(self) -> np.ndarray:
        """All candidate grasps (G, 4, 4) in the world frame at the object's current pose."""
        if self._episode != self.env.episode:
            self._plan()
        return self.env.object_pose() @ self._grasps_obj

    def chosen_grasp(self) -> np.ndarray:
        """T_world_grasp: nearest (control-point distance) feasible grasp of the goal set."""
        grasps = self.grasp_set()
        if len(grasps) == 0:  # nothing fits: aim straight down at the object's centre
            fallback = np.eye(4)
            fallback[:3, :3] = geo.frame_from_z_axis(np.array([0, 0, -1.0]), np.array([0, 1.0, 0]))
            fallback[:3, 3] = self.env.scene.object_centre()
            return fallback
        t_world_ee, t_world_obj = self.env.ee_pose(), self.env.object_pose()
        hull = geo.gripper_hull_points()
        hull = np.concatenate([hull, hull - [0.0, 0.0, self.config.standoff]])  # and pre-grasp
        heights = np.einsum("gj,pj->gp", grasps[:, 2, :3], hull) + grasps[:, None, 2, 3]
        clear = heights.min(axis=1) > self.config.table_clearance
        cps = geo.gripper_control_points()
        ee_cps = geo.transform_points(t_world_ee, cps)
        grasp_cps = np.einsum("gij,pj->gpi", grasps[:, :3, :3], cps) + grasps[:, None, :3, 3]
        dist = np.abs(grasp_cps - ee_cps).sum(axis=2).mean(axis=1)
        for index in np.argsort(np.where(clear, dist, dist + 1e3)):
            if self._reachable(int(index), grasps[index], t_world_obj):
                return grasps[index]
        return grasps[int(np.argmin(dist))]

    # ----- labels -----
    def goal_pose(self) -> np.ndarray:
        """g*_t = T_ee⁻¹ T_grasp (4, 4): the chosen grasp relative to the current EE."""
        return geo.invert(self.env.ee_pose()) @ self.chosen_grasp()

    def target_pose(self, goal: np.ndarray | None = None) -> np.ndarray:
        """T_ee⁻¹ T_target (4, 4): where the expert heads now, the pre-grasp or the grasp."""
        goal = self.goal_pose() if goal is None else goal
        ee_in_grasp = geo.invert(goal)  # the EE seen from the grasp frame
        lateral = float(np.linalg.norm(ee_in_grasp[:2, 3]))
        along = float(ee_in_grasp[2, 3])
        angle = geo.rotation_angle(goal[:3, :3])
        cfg = self.config
        in_corridor = (lateral < cfg.corridor_radius and angle < np.deg2rad(cfg.corridor_angle_deg)
                       and -cfg.standoff - 0.03 < along < 0.01)
        return goal if in_corridor else goal @ self._pre

    def action(self) -> np.ndarray:
        """a*_t (6,) float32 in [-1, 1]: the env action moving straight at the current target."""
        env = self.env
        delta = self.target_pose()
        act = geo.delta_to_action(delta, env.config.max_translation, env.max_rotation)
        return act.astype(np.float32)


def run_expert_episodes(split: str = "train", episodes: int = 100, seed: int = 0,
                        noise: float | DartNoise = 0.0, **env_kwargs: Any) -> dict[str, Any]:
    """Roll out the expert; episode i uses ``reset(seed=seed + i)``.

    Returns ``episodes``, ``success_rate``, ``successes`` (per episode), ``mean_steps``,
    ``wall_time_s``, ``steps_per_s`` (env steps incl. resets and planning) and
    ``expert_ms`` (mean wall time of one `GraspExpert.action` call).
    """
    dart = noise if isinstance(noise, DartNoise) else DartNoise(sigma=float(noise))
    env = PandaGraspEnv(split=split, **env_kwargs)
    expert = GraspExpert(env)
    rng = np.random.default_rng(seed)
    successes, steps, expert_time = [], 0, 0.0
    start = time.perf_counter()
    try:
        for i in range(episodes):
            env.reset(seed=seed + i)
            done, info = False, {}
            while not done:
                tick = time.perf_counter()
                label = expert.action()
                expert_time += time.perf_counter() - tick
                _, _, terminated, truncated, info = env.step(dart.perturb(label, rng))
                steps += 1
                done = terminated or truncated
            successes.append(bool(info["success"]))
    finally:
        env.close()
    wall = time.perf_counter() - start
    return {"split": split, "episodes": episodes, "seed": seed,
            "noise": {"sigma": dart.sigma, "push_prob": dart.push_prob},
            "success_rate": float(np.mean(successes)), "successes": successes,
            "mean_steps": steps / episodes, "wall_time_s": wall, "steps_per_s": steps / wall,
            "expert_ms": 1e3 * expert_time / max(steps, 1)}
