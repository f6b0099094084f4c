"""`tdrl/PandaGrasp-v0`: 6D grasping of one object from a hand-camera point cloud.

A Franka Panda in PyBullet (DIRECT, CPU) starts 0.2–0.5 m from an object lying on the table,
facing it. Each step the agent commands a bounded delta pose of the end effector (EE) in the
EE frame; the wrist depth camera's object pixels are back-projected, accumulated in the world
frame over the episode and returned in the current EE frame. When the object is deep enough
between the fingers, or at the horizon T, the gripper closes and lifts: reward 1 iff the object
rises more than 8 cm. ``motion="handover"`` has a hand carry the object until the gripper has
closed (`motion`); ``objects=PATH`` replaces the split's objects by the user's (`user_objects`).
See docs/grasping.md for the full task description and measured numbers.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import tempfile
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as pb

from tdrl.envs.grasp import geometry as geo
from tdrl.envs.grasp.motion import MOTIONS, HandoverConfig, HandoverMotion
from tdrl.envs.grasp.objects import SPLITS, ObjectSpec, data_path, object_split
from tdrl.errors import UserError


@dataclass(frozen=True)
class GraspConfig:
    """Every knob of `PandaGraspEnv`; pass any of them as a keyword to the env."""

    split: str = "train"
    """Object set: ``train`` (random_urdfs 000–799), ``test`` (800–999) or ``shapes``."""
    num_points: int = 1024
    """Points in the observed cloud (resampled from the accumulated cloud every step)."""
    horizon: int = 25
    """T: agent steps before the grasp is attempted regardless of the gripper's position."""
    camera_size: int = 112
    """Width and height (pixels) of the wrist depth camera."""
    camera_fov: float = 60.0
    """Vertical field of view of the wrist camera, degrees."""
    include_gripper_points: bool = False
    """Add ``gripper_points``: the 6 control points of the gripper in the EE frame."""
    max_translation: float = 0.03
    """Metres per step along each EE axis for an action component of ±1."""
    max_rotation_deg: float = 15.0
    """Degrees per step about each EE axis (rotation-vector component) for an action of ±1."""
    substeps: int = 24
    """Physics steps at 240 Hz per agent step (0.1 s), enough for the arm to track the IK."""
    start_distance: tuple[float, float] = (0.2, 0.5)
    """Range of the start distance between the EE and the object's centre, metres."""
    start_cone_deg: float = 60.0
    """Half-angle from vertical of the sphere cap on which the EE starts."""
    start_jitter_deg: float = 10.0
    """Largest tilt of the start approach axis away from the object's centre."""
    close_depth: float = 0.015
    """The grasp is attempted once the object reaches this deep between the fingers, metres."""
    lift_success: float = 0.08
    """The object must rise more than this (metres) after close-and-lift for reward 1."""
    voxel_size: float = 0.004
    """Voxel edge used to de-duplicate the accumulated world-frame cloud, metres."""
    cloud_memory: int = 0
    """Camera frames the observed cloud is made of: 0 every frame of the episode (GA-DDPG's
    accumulation in the world frame); k > 0 the last k frames that saw the object, so an
    object that moves leaves no trail of points where it was."""
    point_age: bool = False
    """Give every observed point a 4th value, its age: how many agent steps ago its camera frame
    was taken (0 for a frame of the current step), so a policy can tell where a moving object
    was from where it is (``points`` then has shape (N, 4)). Needs ``cloud_memory`` ≥ 1; each
    frame is de-duplicated on its own, so the points of the newest frame are exactly the cloud
    of ``cloud_memory=1``."""
    render_size: tuple[int, int] = (320, 240)
    """Width and height of ``render()``'s third-person RGB frame."""
    motion: str = "none"
    """``none``: the object rests on the table. ``handover``: a hand carries it along a smooth
    random path until the fingers have closed, then lets go (`motion.HandoverMotion`)."""
    motion_prob: float = 1.0
    """``motion="handover"``: probability that an episode's object is carried; the others rest
    as with ``motion="none"`` (one env mixing moving and resting objects, for training)."""
    handover_speed: tuple[float, float] = (0.02, 0.05)
    """``motion="handover"``: range of each move's mean speed, m/s (peak 1.875× the mean)."""
    handover_reach: float = 0.08
    """``motion="handover"``: largest horizontal distance from the start, metres."""
    objects: str | None = None
    """A folder or glob of the user's ``.urdf`` files or ``.obj`` meshes; replaces ``split``'s
    objects (`user_objects.load_user_objects`)."""

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"split={self.split!r} is unknown; use one of {', '.join(SPLITS)}")
        for name in ("num_points", "horizon", "camera_size", "substeps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)}")
        lo, hi = self.start_distance
        if not 0.1 <= lo <= hi <= 0.7:
            raise ValueError(f"start_distance={self.start_distance} must satisfy 0.1 ≤ lo ≤ hi "
                             "≤ 0.7 m (the Panda cannot reach further)")
        if not 0.0 < self.close_depth < 0.04:
            raise ValueError(f"close_depth={self.close_depth} must lie in (0, 0.04) m, the "
                             "finger length")
        if not 10.0 <= self.camera_fov <= 120.0:
            raise ValueError(f"camera_fov={self.camera_fov} must be a field of view in degrees, "
                             "10–120")
        if self.max_translation <= 0.0 or self.max_rotation_deg <= 0.0:
            raise ValueError("max_translation and max_rotation_deg must be positive step bounds")
        if self.motion not in MOTIONS:
            raise ValueError(f"motion={self.motion!r} is unknown; use one of {', '.join(MOTIONS)}")
        if self.cloud_memory < 0:
            raise ValueError(f"cloud_memory={self.cloud_memory} must be >= 0 (0: every frame)")
        if self.point_age and self.cloud_memory < 1:
            raise ValueError("point_age needs the frames kept apart: pass cloud_memory=2 (or "
                             "any k >= 1) with it")
        if not 0.0 <= self.motion_prob <= 1.0:
            raise ValueError(f"motion_prob={self.motion_prob} must lie in [0, 1]")
        self.handover_config()  # validates the handover fields

    def handover_config(self) -> HandoverConfig:
        """The trajectory parameters of ``motion="handover"``."""
        return HandoverConfig(speed=tuple(self.handover_speed),  # type: ignore[arg-type]
                              reach=float(self.handover_reach))


# ----- the simulator: everything that talks to PyBullet lives below, up to PandaGraspEnv -----
_ARM = tuple(range(7))
_FINGERS = (9, 10)
_EE_LINK = 11  # panda_grasptarget: between the fingertips
_ARM_FORCES = (87.0,) * 4 + (12.0,) * 3  # the URDF's effort limits
_HOME = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, np.pi / 4)  # arm away from the table, hand down
_LOWER = (-2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671)
_UPPER = (2.9671, 1.8326, 2.9671, 0.0, 2.9671, 3.8223, 2.9671)
_RANGES = tuple(u - lo for u, lo in zip(_UPPER, _LOWER, strict=True))
_OBJECT_REGION = ((0.45, 0.65), (-0.15, 0.15))  # x, y ranges on the table, metres
_CAMERA_NEAR, _CAMERA_FAR = 0.02, 1.5
# Wrist camera: on the hand's front face, 5 cm to its side (+x in the EE frame) and 3.5 cm behind
# the fingertips, so the hand body stays behind it; toed in so its optical axis crosses the
# gripper axis 25 cm ahead. OpenGL cameras look along their -z.
_T_EE_CAMERA = np.eye(4)
_T_EE_CAMERA[:3, :3] = geo.frame_from_z_axis(-np.array([-0.05, 0.0, 0.285]), np.array([0, -1, 0]))
_T_EE_CAMERA[:3, 3] = (0.05, 0.0, -0.035)


class BulletClient:
    """PyBullet bound to one private DIRECT physics server.

    Like `pybullet_utils.bullet_client.BulletClient`, which however prints ``argv[0]=`` on
    stdout when it connects and would corrupt ``tdrl grasp expert --json``.
    """

    def __init__(self) -> None:
        self.client_id = pb.connect(pb.DIRECT)

    def __getattr__(self, name: str) -> Any:
        attribute = getattr(pb, name)
        if callable(attribute):
            attribute = functools.partial(attribute, physicsClientId=self.client_id)
            setattr(self, name, attribute)  # bind once; later look-ups skip __getattr__
        return attribute

    def disconnect(self) -> None:
        pb.disconnect(physicsClientId=self.client_id)


def _panda_urdf_with_collision_visuals(data: str) -> str:
    """Write (once) a copy of the Panda URDF whose visuals are its collision meshes.

    TinyRenderer's cost grows with triangles; the collision meshes make the wrist camera
    ≈ 4× faster (GRASPING.md) while the robot still looks like a Panda.
    """
    src = os.path.join(data, "franka_panda", "panda.urdf")
    meshes = os.path.join(data, "franka_panda", "meshes", "collision") + os.sep
    # the copy holds absolute mesh paths, so it is keyed by the pybullet_data it points into:
    # another venv (or a deleted one) must never hand its copy to this one
    key = hashlib.sha1(meshes.encode()).hexdigest()[:12]
    dst = os.path.join(tempfile.gettempdir(),
                       f"tdrl_panda_collision_visuals_{os.getuid()}_{key}.urdf")
    if not os.path.exists(dst):
        with open(src) as f:
            text = f.read()
        text = text.replace("package://meshes/visual/", meshes)
        text = text.replace("package://meshes/collision/", meshes)
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(dst), suffix=".urdf")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, dst)  # atomic, so parallel workers never read a half-written file
    return dst


def _sample_cap(rng: np.random.Generator, cone: float, azimuth_centre: float) -> np.ndarray:
    """Unit vector uniform (by area) on the cap within ``cone`` of +z, azimuth ±90° around
    ``azimuth_centre`` (the half facing the robot, where the arm can reach)."""
    cos_theta = rng.uniform(np.cos(cone), 1.0)
    sin_theta = np.sqrt(1.0 - cos_theta**2)
    phi = azimuth_centre + rng.uniform(-np.pi / 2, np.pi / 2)
    return np.array([sin_theta * np.cos(phi), sin_theta * np.sin(phi), cos_theta])


class PandaKinematics:
    """Inverse kinematics on a private, physics-free copy of the Panda.

    PyBullet's IK takes one damped-least-squares solve from the body's *current* joints and can
    miss a 15° wrist turn by 3 cm. Re-seeding it from its own answer on a kinematic twin
    converges to < 1 mm without disturbing the simulated robot (or its contacts).
    """

    def __init__(self, panda_urdf: str) -> None:
        self.bullet = BulletClient()
        self.robot = self.bullet.loadURDF(panda_urdf, useFixedBase=True)
        self.lower, self.upper = _LOWER, _UPPER

    def fk(self, arm: tuple[float, ...]) -> np.ndarray:
        """T_world_ee (4, 4) of arm joint positions (7,), base at the world origin."""
        self.bullet.resetJointStatesMultiDof(self.robot, _ARM, [[float(q)] for q in arm])
        state = self.bullet.getLinkState(self.robot, _EE_LINK, computeForwardKinematics=True)
        return geo.pose_to_matrix(np.array(state[4]), np.array(state[5]))

    def solve(self, target: np.ndarray, seed: tuple[float, ...], passes: int = 6,
              tol: tuple[float, float] = (1e-3, np.deg2rad(0.5))
              ) -> tuple[tuple[float, ...], float, float]:
        """Joints reaching ``target`` from ``seed``: (joints, position error m, angle error rad)."""
        pos, quat = geo.matrix_to_pose(target)
        arm = tuple(seed)
        pos_err = rot_err = np.inf
        for _ in range(passes):
            current = self.fk(arm)
            pos_err = float(np.linalg.norm(current[:3, 3] - target[:3, 3]))
            rot_err = geo.rotation_angle(current[:3, :3].T @ target[:3, :3])
            if pos_err < tol[0] and rot_err < tol[1]:
                break
            q = self.bullet.calculateInverseKinematics(
                self.robot, _EE_LINK, pos, quat, lowerLimits=_LOWER, upperLimits=_UPPER,
                jointRanges=_RANGES, restPoses=_HOME, maxNumIterations=50,
                residualThreshold=1e-5)
            arm = tuple(np.clip(q[:7], _LOWER, _UPPER))
        else:
            current = self.fk(arm)
            pos_err = float(np.linalg.norm(current[:3, 3] - target[:3, 3]))
            rot_err = geo.rotation_angle(current[:3, :3].T @ target[:3, :3])
        return arm, pos_err, rot_err

    def close(self) -> None:
        self.bullet.disconnect()


class PandaScene:
    """Table, Panda and one object in a private PyBullet DIRECT client."""

    def __init__(self, split: str, camera_size: int, camera_fov: float, substeps: int,
                 objects: tuple[ObjectSpec, ...] | None = None) -> None:
        self.objects = object_split(split) if objects is None else objects
        self.substeps = substeps
        self.bullet = BulletClient()
        self._data = data_path()
        self._panda_urdf = _panda_urdf_with_collision_visuals(self._data)
        self.kinematics = PandaKinematics(self._panda_urdf)
        self._size = camera_size
        self._fov = camera_fov
        self._projection = self.bullet.computeProjectionMatrixFOV(
            camera_fov, 1.0, _CAMERA_NEAR, _CAMERA_FAR)
        # Normalised device coordinates of every pixel centre, for back-projection.
        ndc = (np.arange(camera_size) + 0.5) / camera_size * 2.0 - 1.0
        self._ndc_x, self._ndc_y = np.meshgrid(ndc, -ndc)
        self.robot = self.object = self.table = self._slab = -1
        self.object_name = ""
        self.object_scale = 1.0
        self.rest_height = 0.0
        # a hand carrying the object (motion="handover"): its path, the object's pose and box
        # centre when the carry began, and the time since then (seconds of simulation)
        self._motion: HandoverMotion | None = None
        self._motion_start = np.eye(4)
        self._motion_centre = np.zeros(3)
        self.motion_time = 0.0

    # ----- episode set-up -----
    def reset(self, rng: np.random.Generator, start_distance: tuple[float, float], cone: float,
              jitter: float) -> None:
        """New object at a random settled pose, EE on the start cap facing it."""
        # The world is built once; removing the object clears all of its contacts and the arm's
        # joints and motors are reset, so a seed replays exactly whatever ran before (tested).
        if self.robot < 0:
            self._build_world()
        self._motion = None  # the hand of the previous episode lets go
        for _ in range(200):  # a built-in object needs a few tries; a user's may never settle
            spec = self.objects[int(rng.integers(len(self.objects)))]
            scale = float(rng.uniform(*spec.scale))
            for _ in range(3):
                if self._place_object(spec, scale, rng) and self._place_robot(
                        rng, start_distance, cone, jitter):
                    self.object_name, self.object_scale = spec.name, scale
                    return
        raise UserError(f"no object of {', '.join(o.name for o in self.objects[:5])}"
                        f"{' …' if len(self.objects) > 5 else ''} came to rest upright within "
                        "reach in 600 tries; pass objects with a flat base that fit the gripper")

    # ----- a hand carrying the object (motion="handover") -----
    def carry(self, motion: HandoverMotion) -> None:
        """From now until `release_object`, hold the object on ``motion``'s path (kinematic:
        its pose and velocity are set after every physics step)."""
        self._motion = motion
        self._motion_start = self.object_pose()
        self._motion_centre = self.object_centre()
        self.motion_time = 0.0

    @property
    def carried(self) -> bool:
        """Is a hand holding the object?"""
        return self._motion is not None

    @property
    def motion(self) -> HandoverMotion | None:
        """The hand's path while it carries the object, else None."""
        return self._motion

    def carried_pose(self, t: float) -> np.ndarray:
        """T_world_object (4, 4) where the hand holds the object at time ``t`` (seconds)."""
        if self._motion is None:
            raise RuntimeError("the object is not carried")
        return self._motion.pose(self._motion_start, self._motion_centre, t)[0]

    def release_object(self) -> None:
        """The hand lets go; the object keeps its velocity and obeys physics from now on."""
        self._motion = None

    def _carry_step(self) -> None:
        assert self._motion is not None
        self.motion_time += 1.0 / 240.0
        pose, linear, angular = self._motion.pose(self._motion_start, self._motion_centre,
                                                  self.motion_time)
        pos, quat = geo.matrix_to_pose(pose)
        self.bullet.resetBasePositionAndOrientation(self.object, pos, quat)
        self.bullet.resetBaseVelocity(self.object, linear, angular)

    def _build_world(self) -> None:
        b = self.bullet
        b.resetSimulation()
        b.setGravity(0.0, 0.0, -9.81)
        b.setTimeStep(1.0 / 240.0)
        # A plain box table, top at z = 0: TinyRenderer draws it 2.5× faster than plane.urdf's
        # textured 100 m mesh, which dominated the wrist camera's cost.
        half = (0.6, 0.6, 0.025)
        self.table = b.createMultiBody(
            0.0, b.createCollisionShape(pb.GEOM_BOX, halfExtents=half),
            b.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=(0.55, 0.45, 0.35, 1)),
            basePosition=(0.4, 0.0, -half[2]))
        b.changeDynamics(self.table, -1, lateralFriction=1.0)
        self.robot = b.loadURDF(self._panda_urdf, useFixedBase=True)
        self._slab = b.createCollisionShape(pb.GEOM_BOX, halfExtents=(0.008, 0.025, 0.005))
        self.object = -1

    def _place_object(self, spec: ObjectSpec, scale: float, rng: np.random.Generator) -> bool:
        """Drop the object with random yaw and position; False if it did not settle upright."""
        b = self.bullet
        if self.object >= 0:
            b.removeBody(self.object)
        self._set_joints(_HOME, fingers=0.04)  # out of the way while the object settles
        self._hold(_HOME)
        (x_lo, x_hi), (y_lo, y_hi) = _OBJECT_REGION
        xy = np.array([rng.uniform(x_lo, x_hi), rng.uniform(y_lo, y_hi)])
        upright = geo.quat_to_matrix(b.getQuaternionFromEuler(spec.upright_rpy))
        yaw = geo.rotvec_to_matrix(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]))
        quat = geo.matrix_to_quat(yaw @ upright)
        self.object = b.loadURDF(os.path.join(self._data, spec.urdf), (xy[0], xy[1], 0.5), quat,
                                 globalScaling=scale)
        # random_urdfs have no rolling resistance, so round blobs rock for seconds; a little,
        # as any real object has, lets them come to rest in a fraction of the time.
        b.changeDynamics(self.object, -1, rollingFriction=0.001, spinningFriction=0.001)
        lo, _ = b.getAABB(self.object)
        b.resetBasePositionAndOrientation(self.object, (xy[0], xy[1], 0.5 - lo[2] + 0.002), quat)
        still = 0
        for _ in range(20):  # up to 2 s; most objects are still after 0.3 s
            self._simulate(24)
            lin, ang = b.getBaseVelocity(self.object)
            still = still + 1 if np.linalg.norm(lin) < 5e-3 and np.linalg.norm(ang) < 5e-2 else 0
            if still == 2:
                break
        else:
            return False  # still rocking: unstable
        pose = self.object_pose()
        up = pose[:3, :3] @ upright.T @ (0.0, 0.0, 1.0)  # the object's own up axis, in the world
        tilted = up[2] < np.cos(np.deg2rad(50.0))
        rolled = np.linalg.norm(pose[:2, 3] - xy) > 0.05
        self.rest_height = float(pose[2, 3])
        return not (tilted or rolled)

    def _place_robot(self, rng: np.random.Generator, start_distance: tuple[float, float],
                     cone: float, jitter: float) -> bool:
        """EE on the cap around the object, approach axis at it up to ``jitter``; IK-checked,
        collision-free and with the object in the camera's view."""
        centre = self.object_centre()
        for _ in range(10):
            direction = _sample_cap(rng, cone, np.arctan2(-centre[1], -centre[0]))
            approach = geo.rotvec_to_matrix(self._random_tilt(rng, jitter)) @ -direction
            rot = geo.frame_from_z_axis(approach, np.cross(approach, (0.0, 0.0, 1.0)) + 1e-3)
            roll = geo.rotvec_to_matrix(approach * rng.uniform(-np.pi / 2, np.pi / 2))
            target = np.eye(4)
            target[:3, :3] = roll @ rot
            target[:3, 3] = centre + rng.uniform(*start_distance) * direction
            if self._teleport_ee(target) and not self._robot_in_contact() and len(
                    self.camera_object_points()) >= 10:
                return True
        return False

    @staticmethod
    def _random_tilt(rng: np.random.Generator, max_angle: float) -> np.ndarray:
        axis = rng.normal(size=3)
        return axis / np.linalg.norm(axis) * rng.uniform(0.0, max_angle)

    def _teleport_ee(self, target: np.ndarray) -> bool:
        """Set the arm joints (no dynamics) so the EE reaches ``target``; False if IK fails."""
        arm, pos_err, rot_err = self.kinematics.solve(target, _HOME, passes=10)
        if pos_err > 3e-3 or rot_err > np.deg2rad(2.0):
            return False
        self._set_joints(arm, fingers=0.04)
        self._hold(arm)
        return True

    def _robot_in_contact(self) -> bool:
        b = self.bullet
        b.performCollisionDetection()
        near_object = b.getClosestPoints(self.robot, self.object, 0.01)
        # Link 0 stands on the table by construction; any other link touching it is a clash.
        near_table = [c for c in b.getClosestPoints(self.robot, self.table, 0.01) if c[3] > 1]
        return bool(near_object or near_table)

    # ----- joint-level control -----
    def _ik(self, target: np.ndarray) -> tuple[float, ...]:
        return self.kinematics.solve(target, self.arm_positions())[0]

    def _set_joints(self, arm: tuple[float, ...], fingers: float) -> None:
        for j, q in zip(_ARM, arm, strict=True):
            self.bullet.resetJointState(self.robot, j, q)
        for j in _FINGERS:
            self.bullet.resetJointState(self.robot, j, fingers)

    def arm_positions(self) -> tuple[float, ...]:
        return tuple(s[0] for s in self.bullet.getJointStates(self.robot, _ARM))

    def _hold(self, arm: tuple[float, ...], fingers: float = 0.04, finger_force: float = 40.0
              ) -> None:
        b = self.bullet
        b.setJointMotorControlArray(self.robot, _ARM, pb.POSITION_CONTROL, targetPositions=arm,
                                    forces=_ARM_FORCES)
        b.setJointMotorControlArray(self.robot, _FINGERS, pb.POSITION_CONTROL,
                                    targetPositions=(fingers, fingers),
                                    forces=(finger_force, finger_force))

    def _simulate(self, steps: int) -> None:
        for _ in range(steps):
            self.bullet.stepSimulation()
            if self._motion is not None:  # the hand overrides whatever physics did to it
                self._carry_step()

    def move_ee_to(self, target: np.ndarray, fingers: float = 0.04, steps: int | None = None
                   ) -> None:
        """Drive the arm (position control, physics on) towards the IK solution of ``target``."""
        self._hold(self._ik(target), fingers)
        self._simulate(self.substeps if steps is None else steps)

    def close_and_lift(self) -> float:
        """Close the fingers, lift 15 cm, hold; return how far the object rose (metres)."""
        arm = self.arm_positions()
        self._hold(arm, fingers=0.0)
        self._simulate(72)
        if self._motion is not None:
            # the hand lets go once the fingers are shut; the lift is measured from here
            self.release_object()
            self.rest_height = float(self.object_pose()[2, 3])
        start = self.ee_pose()
        for k in range(1, 7):
            target = start.copy()
            target[2, 3] += 0.025 * k  # straight up in the world
            self.move_ee_to(target, fingers=0.0, steps=24)
        self._simulate(48)
        return float(self.object_pose()[2, 3]) - self.rest_height

    # ----- state queries -----
    def ee_pose(self) -> np.ndarray:
        state = self.bullet.getLinkState(self.robot, _EE_LINK, computeForwardKinematics=True)
        return geo.pose_to_matrix(np.array(state[4]), np.array(state[5]))

    def object_pose(self) -> np.ndarray:
        pos, quat = self.bullet.getBasePositionAndOrientation(self.object)
        return geo.pose_to_matrix(np.array(pos), np.array(quat))

    def object_centre(self) -> np.ndarray:
        """Centre of the object's world-axis-aligned bounding box."""
        lo, hi = self.bullet.getAABB(self.object)
        return (np.array(lo) + np.array(hi)) / 2.0

    def object_depth_between_fingers(self, depth: float) -> bool:
        """True once the object reaches ``depth`` metres between the open fingers: it overlaps
        a thin slab across the finger gap, ``depth`` behind the fingertips."""
        slab = np.eye(4)
        slab[:3, 3] = (0.0, 0.0, -depth - 0.005)
        pos, quat = geo.matrix_to_pose(self.ee_pose() @ slab)
        hits = self.bullet.getClosestPoints(
            bodyA=self.object, bodyB=-1, distance=0.0, collisionShapeB=self._slab,
            collisionShapePositionB=pos, collisionShapeOrientationB=quat)
        return len(hits) > 0

    # ----- cameras -----
    def camera_object_points(self) -> np.ndarray:
        """World-frame points (M, 3) of the object pixels seen by the wrist depth camera."""
        t_world_cam = self.ee_pose() @ _T_EE_CAMERA
        view = geo.invert(t_world_cam).flatten(order="F")  # PyBullet wants column-major
        _, _, _, depth, seg = self.bullet.getCameraImage(
            self._size, self._size, view, self._projection, renderer=pb.ER_TINY_RENDERER)
        mask = np.asarray(seg).reshape(self._size, self._size) == self.object
        buf = np.asarray(depth).reshape(self._size, self._size)[mask]
        near, far = _CAMERA_NEAR, _CAMERA_FAR
        z = far * near / (far - (far - near) * buf)  # OpenGL depth buffer -> metric depth
        tan_half = np.tan(np.deg2rad(self._fov) / 2.0)
        cam = np.stack([self._ndc_x[mask] * tan_half * z, self._ndc_y[mask] * tan_half * z, -z],
                       axis=1)
        return geo.transform_points(t_world_cam, cam)

    def third_person_rgb(self, width: int, height: int) -> np.ndarray:
        """An RGB frame (height, width, 3) uint8 from a camera beside the table that frames
        the object and the arm above it."""
        b = self.bullet
        centre = self.object_centre()
        target = (0.5 * centre[0] + 0.15, 0.5 * centre[1], 0.2)
        view = b.computeViewMatrixFromYawPitchRoll(target, 0.9, 60.0, -25.0, 0.0, 2)
        proj = b.computeProjectionMatrixFOV(50.0, width / height, 0.05, 5.0)
        _, _, rgb, _, _ = b.getCameraImage(width, height, view, proj,
                                           renderer=pb.ER_TINY_RENDERER)
        return np.asarray(rgb, dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()

    def close(self) -> None:
        if self.bullet is not None:
            self.bullet.disconnect()
            self.kinematics.close()
            self.bullet = None


class PandaGraspEnv(gym.Env[dict[str, np.ndarray], np.ndarray]):
    """Grasp one object with a Panda from hand-camera point clouds (sparse reward).

    Observation (dict): ``points`` (N, 3) float32, the object's accumulated cloud in the EE
    frame (metres, clipped to ±2; all zeros until the object has been seen); ``time_left`` (1,)
    float32, (T − t)/T; optionally ``gripper_points`` (6, 3). With ``point_age`` the points are
    (N, 4): the 4th value is how many steps ago the point's camera frame was taken. Action:
    Box(-1, 1, (6,)) scaled to a delta pose in the EE frame (`geometry.action_to_delta`).
    Privileged state (object pose, EE pose) is exposed as methods for the expert only, never
    in the observation.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012 (gym API)

    def __init__(self, render_mode: str | None = None, config: GraspConfig | None = None,
                 **overrides: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r} is unsupported; use 'rgb_array'")
        self.config = dataclasses.replace(config or GraspConfig(), **overrides)
        self.render_mode = render_mode
        cfg = self.config
        self._max_rotation = np.deg2rad(cfg.max_rotation_deg)
        # with point_age a 4th column: steps since the point's frame, at most the horizon
        high = np.full((cfg.num_points, 4 if cfg.point_age else 3), 2.0, np.float32)
        low = -high
        if cfg.point_age:
            low[:, 3], high[:, 3] = 0.0, float(cfg.horizon)
        spaces: dict[str, gym.spaces.Space[Any]] = {
            "points": gym.spaces.Box(low, high, dtype=np.float32),
            "time_left": gym.spaces.Box(0.0, 1.0, (1,), np.float32),
        }
        if cfg.include_gripper_points:
            spaces["gripper_points"] = gym.spaces.Box(-1.0, 1.0, (6, 3), np.float32)
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
        objects = None
        if cfg.objects is not None:
            from tdrl.envs.grasp.user_objects import load_user_objects

            objects = load_user_objects(cfg.objects)
        self._handover = cfg.handover_config()
        self.scene = PandaScene(cfg.split, cfg.camera_size, cfg.camera_fov, cfg.substeps,
                                objects)
        self._frames: list[np.ndarray] = []  # cloud_memory > 0: the last frames' points
        self._frame_steps: list[int] = []  # point_age: the step each of those frames was taken
        self._world_points = np.zeros((0, 3))
        self._world_ages = np.zeros(0)  # point_age: steps since each world point was seen
        self._t = 0
        self._episode = 0

    # ----- privileged accessors (for the expert and tests, never part of the observation) ----
    @property
    def t(self) -> int:
        """Agent steps taken in the current episode."""
        return self._t

    @property
    def episode(self) -> int:
        """Number of resets so far; the expert uses it to know when to re-plan from scratch."""
        return self._episode

    @property
    def max_rotation(self) -> float:
        """Radians per step for an action component of ±1."""
        return self._max_rotation

    def ee_pose(self) -> np.ndarray:
        """T_world_ee (4, 4): the current EE (grasp target between the fingertips) pose."""
        return self.scene.ee_pose()

    def object_pose(self) -> np.ndarray:
        """T_world_object (4, 4): the target object's current pose."""
        return self.scene.object_pose()

    def world_points(self) -> np.ndarray:
        """The accumulated object cloud in the world frame (M, 3), before resampling."""
        return self._world_points.copy()

    def world_point_ages(self) -> np.ndarray:
        """``point_age``: steps since each point of `world_points` was seen (M,)."""
        return self._world_ages.copy()

    # ----- gymnasium API -----
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        cfg = self.config
        # All randomness flows from self.np_random, so reset(seed=s) fixes the whole episode.
        self.scene.reset(self.np_random, cfg.start_distance, np.deg2rad(cfg.start_cone_deg),
                         np.deg2rad(cfg.start_jitter_deg))
        # drawn after the scene, so motion="none" draws as before (and motion_prob=1 draws no coin)
        if cfg.motion == "handover" and (cfg.motion_prob >= 1.0
                                         or self.np_random.uniform() < cfg.motion_prob):
            self.scene.carry(HandoverMotion(self._handover, self.np_random))
        self._t = 0
        self._episode += 1
        self._world_points = np.zeros((0, 3))
        self._frames, self._frame_steps = [], []
        self._accumulate()
        return self._observation(), self._info(success=False)

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool,
                                                 dict[str, Any]]:
        cfg = self.config
        delta = geo.action_to_delta(action, cfg.max_translation, self._max_rotation)
        self.scene.move_ee_to(self.scene.ee_pose() @ delta)
        self._t += 1
        self._accumulate()
        # The horizon is part of the MDP (time_left is observed), so reaching T *terminates*:
        # the grasp is attempted and its reward is final. `truncated` is left to outer wrappers.
        terminated = self.scene.object_depth_between_fingers(cfg.close_depth) or (
            self._t >= cfg.horizon)
        reward, success = 0.0, False
        if terminated:
            rise = self.scene.close_and_lift()
            success = rise > cfg.lift_success
            reward = 1.0 if success else 0.0
        return self._observation(), reward, terminated, False, self._info(success)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return self.scene.third_person_rgb(*self.config.render_size)

    def close(self) -> None:
        self.scene.close()

    # ----- observation -----
    def _accumulate(self) -> None:
        new = self.scene.camera_object_points()
        if self.config.point_age:
            self._accumulate_aged(new)
            return
        if self.config.cloud_memory:
            if len(new):  # a frame that missed the object keeps the last ones that saw it
                self._frames = [*self._frames, new][-self.config.cloud_memory:]
            merged = np.concatenate(self._frames) if self._frames else np.zeros((0, 3))
        else:
            merged = np.concatenate([self._world_points, new]) if len(new) else self._world_points
        self._world_points = geo.voxel_downsample(merged, self.config.voxel_size)

    def _accumulate_aged(self, new: np.ndarray) -> None:
        """point_age: the last cloud_memory frames that saw the object, each de-duplicated on
        its own (merged voxels would lose which frame a point came from), with their ages."""
        k = self.config.cloud_memory
        if len(new):
            self._frames = [*self._frames, geo.voxel_downsample(new, self.config.voxel_size)][-k:]
            self._frame_steps = [*self._frame_steps, self._t][-k:]
        if self._frames:
            self._world_points = np.concatenate(self._frames)
            self._world_ages = np.concatenate([np.full(len(f), float(self._t - t))
                                               for f, t in zip(self._frames, self._frame_steps,
                                                               strict=True)])
        else:
            self._world_points, self._world_ages = np.zeros((0, 3)), np.zeros(0)

    def _observation(self) -> dict[str, np.ndarray]:
        cfg = self.config
        n = cfg.num_points
        points = np.zeros((n, 4 if cfg.point_age else 3), np.float32)
        m = len(self._world_points)
        if m:
            # Sample without replacement when there are enough points so none is duplicated.
            idx = self.np_random.choice(m, size=n, replace=m < n)
            local = geo.transform_points(geo.invert(self.scene.ee_pose()), self._world_points[idx])
            points[:, :3] = np.clip(local, -2.0, 2.0)
            if cfg.point_age:
                points[:, 3] = np.minimum(self._world_ages[idx], cfg.horizon)
        obs = {"points": points,
               "time_left": np.array([(cfg.horizon - self._t) / cfg.horizon], np.float32)}
        if cfg.include_gripper_points:
            obs["gripper_points"] = geo.gripper_control_points().astype(np.float32)
        return obs

    def _info(self, success: bool) -> dict[str, Any]:
        return {"success": bool(success), "object": self.scene.object_name,
                "num_world_points": len(self._world_points)}
