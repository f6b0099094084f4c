"""A privileged grasp planner for `PandaGraspEnv`: demonstrations, DAgger and goal labels.

The expert reads the simulator (object pose and shape, robot joints), which the learner never
sees. Once per episode it ray-casts the object's surface and synthesises a goal *set* of
parallel-jaw grasps from many approach directions (top-down and tilted at several azimuths,
closing across the narrow or the wide side, both finger orders). At every call it takes the
grasp nearest to the current EE by root-mean-square control-point distance among those that are
reachable (IK on a kinematic twin, cached) and clear of the table, sticking to its previous
choice unless another is clearly nearer. It moves in joint space to a pre-grasp standoff on the
approach axis, then in a straight line along the axis into the grasp. It replans from whatever
state it is asked about (DAgger labels, pushes) in a few milliseconds once the episode's grasp
set exists; the only memory it keeps is that grasp set, IK seeds and the current choice.

Moving objects (``motion="handover"``): with ``replan="always"`` (the default) the expert reads
the object's pose at every call, aims where the carried object will be one step later (its
velocity is privileged state too) and re-synthesises the grasp set whenever the hand has raised
or lowered the object by 1 cm (grasps of a resting object stop short of the table; in the air
they reach deeper). With ``replan="never"`` it chooses its grasp and pre-grasp at the first
call of the episode and executes them whatever the object does afterwards: an open-loop
planner. On a resting object the two differ only where the arm nudges the object or the
closed-loop expert switches to a grasp that has become nearer.

Labels, matching GA-DDPG: the action a*_t realises ``T_ee⁻¹ T_target`` (clipped to the action
bounds); the goal g*_t = ``T_ee⁻¹ T_grasp`` is the chosen final grasp relative to the current
EE, a 4×4 matrix (`geometry.pose7_from_matrix` turns it into a 7-vector).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from tdrl.envs.grasp import geometry as geo
from tdrl.envs.grasp.env import PandaGraspEnv

REPLAN_MODES = ("always", "never")
"""The valid values of `ExpertConfig.replan`."""


@dataclass(frozen=True)
class ExpertConfig:
    """Tuning of the scripted grasp planner."""

    standoff: float = 0.08
    """Pre-grasp distance behind the grasp along the approach axis, metres."""
    grasp_depth: float = 0.03
    """How far the fingertips reach past the object's nearest surface, metres."""
    min_depth: float = 0.006
    """Shallowest finger depth past the nearest surface worth trying (flat objects), metres."""
    max_width: float = 0.07
    """Widest object slice accepted between the fingers (the Panda opens to 0.08 m)."""
    table_clearance: float = 0.003
    """Lowest height any part of the gripper may have at the grasp or pre-grasp, metres."""
    tilts_deg: tuple[float, ...] = (0.0, 20.0, 35.0)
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
    replan: Literal["always", "never"] = "always"
    """``always``: re-read the object's pose at every call and follow it (closed loop, a
    privileged upper bound when the object moves); a carried object is led by one step of its
    velocity and gets a new grasp set whenever it has risen or dropped 1 cm. ``never``: plan
    once, at the first call of an episode, and execute that plan without looking at the object
    again (open loop)."""

    def __post_init__(self) -> None:
        if not self.tilts_deg or not all(0.0 <= t < 60.0 for t in self.tilts_deg):
            raise ValueError(f"approach tilts must lie in [0, 60) degrees, got {self.tilts_deg}")
        if not 0.0 < self.max_width < 0.08:
            raise ValueError(f"max_width={self.max_width} must lie in (0, 0.08) m")
        if self.standoff <= 0.0 or self.grasp_depth <= 0.0:
            raise ValueError("standoff and grasp_depth must be positive distances in metres")
        if self.replan not in REPLAN_MODES:
            raise ValueError(f"replan={self.replan!r} is unknown; use one of "
                             f"{', '.join(REPLAN_MODES)}")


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
    the whole gripper clears the table; grasps left shallower than `min_depth` are dropped.
    Each grasp also appears with the fingers swapped.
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
                if reach - backoff < cfg.min_depth:
                    continue
                tcp = tcp - backoff * a
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = rot, tcp
            flipped = pose.copy()
            flipped[:3, :2] *= -1.0  # rotated π about the approach axis
            grasps += [pose, flipped]
    return np.array(grasps).reshape(-1, 4, 4)


LabelKind = Literal["expert", "approach"]


def in_corridor(goal: np.ndarray, cfg: ExpertConfig) -> bool:
    """Is the EE on the approach axis behind the grasp, oriented like it? goal = T_ee⁻¹ T_grasp."""
    ee_in_grasp = geo.invert(goal)  # the EE seen from the grasp frame
    lateral = float(np.linalg.norm(ee_in_grasp[:2, 3]))
    along = float(ee_in_grasp[2, 3])
    return (lateral < cfg.corridor_radius
            and geo.rotation_angle(goal[:3, :3]) < np.deg2rad(cfg.corridor_angle_deg)
            and -cfg.standoff - 0.03 < along < 0.01)


def approach_target(goal: np.ndarray, cfg: ExpertConfig) -> np.ndarray:
    """T_ee⁻¹ T_target (4, 4) of a label that never backs away from the grasp.

    In the corridor it is the expert's (the grasp itself). Off it the expert heads back to the
    pre-grasp, which on a learner's state a little beside the axis means "retreat 3 cm": cloned
    by DAgger, such labels teach the learner to back off exactly where it is close. Here the
    target is instead the point of the approach axis at the EE's own depth (clamped between the
    pre-grasp and the grasp), oriented like the grasp: correct sideways and in rotation, keep
    the depth gained; from behind the pre-grasp that point *is* the pre-grasp.
    """
    if in_corridor(goal, cfg):
        return goal
    along = float(geo.invert(goal)[2, 3])  # the EE's depth on the grasp's approach axis
    on_axis = np.eye(4)
    on_axis[2, 3] = min(max(along, -cfg.standoff), 0.0)
    return goal @ on_axis


_JOINT_MARGIN = 0.1  # rad
_STICKY = 1.25  # keep the current grasp unless another is this many times nearer
_RESYNTHESIS_RISE = 0.01  # m: a carried object this far up or down gets a new grasp set


class GraspExpert:
    """Privileged expert for a `PandaGraspEnv` (pass the env, wrapped or not)."""

    def __init__(self, env: Any, config: ExpertConfig | None = None) -> None:
        self.env: PandaGraspEnv = env.unwrapped
        self.config = config or ExpertConfig()
        self._approaches = _approach_directions(self.config.tilts_deg, self.config.azimuths)
        self._episode = -1
        self._grasps_obj = np.zeros((0, 4, 4))  # candidate grasps in the object frame
        self._unreachable: dict[int, np.ndarray] = {}  # grasp index -> object pose when checked
        self._solutions: dict[int, tuple[tuple[float, ...], tuple[float, ...]]] = {}  # IK
        self._current: int | None = None  # index of the grasp being executed
        self._pre_joints: tuple[float, ...] | None = None  # IK of its pre-grasp
        # replan="never": the object's pose and box centre when the episode's plan was made,
        # and the plan itself (world grasp, pre-grasp joints), fixed for the whole episode
        self._plan_pose = np.eye(4)
        self._plan_centre = np.zeros(3)
        self._frozen: tuple[np.ndarray, tuple[float, ...] | None] | None = None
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
        self._unreachable, self._solutions = {}, {}
        self._current = None
        self._plan_pose, self._plan_centre, self._frozen = t_world_obj, centre, None
        self._episode = self.env.episode

    def _object_pose(self) -> np.ndarray:
        """The object pose the expert acts on: the current one, or with ``replan="never"``
        the one it planned from."""
        if self.config.replan == "never":
            return self._plan_pose
        pose = self.env.object_pose()
        if self.env.scene.carried:  # aim where a carried object will be after this step
            linear, _ = self.env.scene.bullet.getBaseVelocity(self.env.scene.object)
            pose[:3, 3] += np.asarray(linear) * self.env.config.substeps / 240.0
        return pose

    def _feasible(self, index: int, grasp: np.ndarray, t_world_obj: np.ndarray
                  ) -> tuple[float, ...] | None:
        """Joints of the pre-grasp if IK reaches it and then the grasp, else None.

        The first IK of a grasp is seeded from the arm's current joints (the nearest branch),
        later ones from its previous solution, which is exact until the object moves: a
        re-check then costs two forward-kinematics calls. Every joint must stay 0.1 rad inside
        its limits, leaving the wrist room to correct tracking errors. Failures are cached
        until the object moves (> 1 cm or 10°).
        """
        cached = self._unreachable.get(index)
        if cached is not None:
            moved = np.linalg.norm(cached[:3, 3] - t_world_obj[:3, 3]) > 0.01 or (
                geo.rotation_angle(cached[:3, :3].T @ t_world_obj[:3, :3]) > np.deg2rad(10))
            if not moved:
                return None
        kin = self.env.scene.kinematics
        seeds = self._solutions.get(index)
        seed = seeds[0] if seeds else self.env.scene.arm_positions()
        solutions = []
        for k, pose in enumerate((grasp @ self._pre, grasp)):
            if seeds:
                seed = seeds[k]
            seed, pos_err, rot_err = kin.solve(pose, seed, passes=5, tol=(2e-3, np.deg2rad(1)))
            room = np.minimum(np.subtract(seed, kin.lower), np.subtract(kin.upper, seed))
            if pos_err > 5e-3 or rot_err > np.deg2rad(3.0) or np.any(room < _JOINT_MARGIN):
                self._unreachable[index] = t_world_obj
                self._solutions.pop(index, None)
                return None
            solutions.append(seed)
        self._unreachable.pop(index, None)
        self._solutions[index] = (solutions[0], solutions[1])
        return solutions[0]

    def grasp_set(self) -> np.ndarray:
        """All candidate grasps (G, 4, 4) in the world frame at the object's current pose."""
        if self._episode != self.env.episode:
            self._plan()
        elif self._lifted_since_plan():
            self._replan_in_air()
        return self._object_pose() @ self._grasps_obj

    def _lifted_since_plan(self) -> bool:
        """Has a hand raised or lowered the object > 1 cm since its grasp set was made?

        Grasps of an object on the table stop short of it to clear the table; in the air they
        may reach deeper, so the closed-loop expert re-synthesises (a carried object only, so
        a resting object's episode plays exactly as without this).
        """
        return (self.config.replan == "always" and self.env.scene.carried and abs(
            self.env.object_pose()[2, 3] - self._plan_pose[2, 3]) > _RESYNTHESIS_RISE)

    def _replan_in_air(self) -> None:
        """A new grasp set at the current pose, continuing with its grasp nearest the old one."""
        previous = None
        if self._current is not None and self._current < len(self._grasps_obj):
            previous = self.env.object_pose() @ self._grasps_obj[self._current]
        self._plan()
        if previous is not None and len(self._grasps_obj):
            grasps = self.env.object_pose() @ self._grasps_obj
            self._current = int(np.argmin(geo.control_point_rms(previous, grasps)))

    def chosen_grasp(self) -> np.ndarray:
        """T_world_grasp: the feasible grasp of the goal set nearest to the EE.

        Nearest by root-mean-square control-point distance (`geometry.control_point_rms`,
        which, unlike L1, tells a grasp from its finger-swapped twin from afar), with
        hysteresis: the grasp being executed is kept unless another becomes 1.25× nearer or it
        turns infeasible, so two almost equally near grasps cannot make the arm dither.
        """
        grasps = self.grasp_set()
        if self._frozen is not None:  # replan="never": the plan made at the episode's start
            grasp, self._pre_joints = self._frozen
            return grasp
        grasp = self._choose(grasps)
        if self.config.replan == "never":
            self._frozen = (grasp, self._pre_joints)
        return grasp

    def _choose(self, grasps: np.ndarray) -> np.ndarray:
        """`chosen_grasp` among ``grasps`` (G, 4, 4); sets the pre-grasp joints it heads for."""
        self._pre_joints = None
        if len(grasps) == 0:  # nothing fits: aim straight down at the object's centre
            fallback = np.eye(4)
            fallback[:3, :3] = geo.frame_from_z_axis(np.array([0, 0, -1.0]), np.array([0, 1.0, 0]))
            centre = self.env.scene.object_centre() if self.config.replan == "always" else (
                self._plan_centre)
            fallback[:3, 3] = centre
            return fallback
        t_world_ee, t_world_obj = self.env.ee_pose(), self._object_pose()
        hull = geo.gripper_hull_points()
        hull = np.concatenate([hull, hull - [0.0, 0.0, self.config.standoff]])  # and pre-grasp
        heights = np.einsum("gj,pj->gp", grasps[:, 2, :3], hull) + grasps[:, None, 2, 3]
        clear = heights.min(axis=1) > self.config.table_clearance - 1e-3
        dist = geo.control_point_rms(t_world_ee, grasps)
        order = [int(i) for i in np.argsort(np.where(clear, dist, dist + 1e3))]
        if self._current is not None and self._current < len(grasps):
            # Try the current grasp first unless a clear rival is much nearer.
            rivals = [i for i in order if i != self._current]
            if not rivals or _STICKY * dist[rivals[0]] >= dist[self._current]:
                order = [self._current, *rivals]
        for index in order:
            joints = self._feasible(index, grasps[index], t_world_obj)
            if joints is not None:
                self._current, self._pre_joints = index, joints
                return grasps[index]
        self._current = None
        return grasps[order[0]]

    # ----- labels -----
    def goal_pose(self) -> np.ndarray:
        """g*_t = T_ee⁻¹ T_grasp (4, 4): the chosen grasp relative to the current EE."""
        return geo.invert(self.env.ee_pose()) @ self.chosen_grasp()

    def _in_corridor(self, goal: np.ndarray) -> bool:
        return in_corridor(goal, self.config)

    def target_pose(self, goal: np.ndarray | None = None) -> np.ndarray:
        """T_ee⁻¹ T_target (4, 4): where the expert heads now, the pre-grasp or the grasp."""
        goal = self.goal_pose() if goal is None else goal
        return goal if self._in_corridor(goal) else goal @ self._pre

    def approach_pose(self, goal: np.ndarray | None = None) -> np.ndarray:
        """T_ee⁻¹ T_target (4, 4) of the goal-directed label (`approach_target`); the expert's
        own roll-outs keep heading for `target_pose`."""
        goal = self.goal_pose() if goal is None else goal
        return approach_target(goal, self.config)

    def label_pose(self, goal: np.ndarray, kind: LabelKind = "expert") -> np.ndarray:
        """The delta an action label realises: ``"expert"`` `target_pose`, ``"approach"``
        `approach_pose`."""
        if kind == "expert":
            return self.target_pose(goal)
        if kind == "approach":
            return self.approach_pose(goal)
        raise ValueError(f"unknown label kind {kind!r}; use 'expert' or 'approach'")

    def action(self) -> np.ndarray:
        """a*_t (6,) float32 in [-1, 1].

        Towards the pre-grasp the expert interpolates in *joint* space (the pose after the
        step is the forward kinematics of a fraction of the way to the pre-grasp's IK
        solution), which never runs the arm into a joint limit or singularity as a Cartesian
        line can; inside the approach corridor it moves in a straight line into the grasp.
        """
        env = self.env
        max_t, max_r = env.config.max_translation, env.max_rotation
        goal = self.goal_pose()
        if self._in_corridor(goal) or self._pre_joints is None:
            return geo.delta_to_action(self.target_pose(goal), max_t, max_r).astype(np.float32)
        kin = env.scene.kinematics
        t_ee_world = geo.invert(env.ee_pose())
        q_now = np.array(env.scene.arm_positions())
        dq = np.array(self._pre_joints) - q_now
        fraction = 1.0
        for _ in range(4):  # shrink the joint step until its Cartesian delta fits the bounds
            delta = t_ee_world @ kin.fk(tuple(q_now + fraction * dq))
            peak = float(np.max(np.abs(geo.delta_to_raw_action(delta, max_t, max_r))))
            if peak <= 1.0:
                break
            fraction /= peak
        return geo.delta_to_action(delta, max_t, max_r).astype(np.float32)


def run_expert_episodes(split: str = "train", episodes: int = 100, seed: int = 0,
                        noise: float | DartNoise = 0.0, expert: ExpertConfig | None = None,
                        **env_kwargs: Any) -> dict[str, Any]:
    """Roll out the expert; episode i uses ``reset(seed=seed + i)``.

    Returns ``episodes``, ``success_rate``, ``successes`` and ``objects`` (per episode),
    ``per_object`` (successes / episodes of each object), ``mean_steps``,
    ``wall_time_s``, ``steps_per_s`` (env steps incl. resets and planning), ``cpu_time_s`` and
    ``steps_per_cpu_s`` (the same per second of this process's CPU time, which a machine shared
    with other jobs does not inflate) and ``expert_ms`` (mean wall time of one
    `GraspExpert.action` call).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    dart = noise if isinstance(noise, DartNoise) else DartNoise(sigma=float(noise))
    env = PandaGraspEnv(split=split, **env_kwargs)
    planner = GraspExpert(env, expert)
    rng = np.random.default_rng(seed)
    successes, objects, steps, expert_time = [], [], 0, 0.0
    start, cpu_start = time.perf_counter(), time.process_time()
    try:
        for i in range(episodes):
            env.reset(seed=seed + i)
            done, info = False, {}
            while not done:
                tick = time.perf_counter()
                label = planner.action()
                expert_time += time.perf_counter() - tick
                _, _, terminated, truncated, info = env.step(dart.perturb(label, rng))
                steps += 1
                done = terminated or truncated
            successes.append(bool(info["success"]))
            objects.append(str(info["object"]))
    finally:
        env.close()
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    return {"split": split, "episodes": episodes, "seed": seed,
            "noise": {"sigma": dart.sigma, "push_prob": dart.push_prob},
            "success_rate": float(np.mean(successes)), "successes": successes,
            "objects": objects, "per_object": {
                name: [sum(ok for ok, o in zip(successes, objects, strict=True) if o == name),
                       objects.count(name)] for name in sorted(set(objects))},
            "mean_steps": steps / episodes, "wall_time_s": wall, "steps_per_s": steps / wall,
            "cpu_time_s": cpu, "steps_per_cpu_s": steps / cpu,
            "expert_ms": 1e3 * expert_time / max(steps, 1)}
