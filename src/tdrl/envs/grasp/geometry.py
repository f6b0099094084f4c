"""Rigid-body pose math for the grasping task (pure numpy, no simulator).

Conventions used across `tdrl.envs.grasp`:

- A pose is a 4×4 homogeneous matrix ``T_a_b`` that maps coordinates in frame ``b`` to frame
  ``a`` (``p_a = T_a_b @ p_b``). ``T_world_ee`` is the end-effector pose in the world.
- Quaternions are ``(x, y, z, w)``, the order PyBullet uses.
- A *7-vector* pose is ``(x, y, z, qx, qy, qz, qw)``; `pose7_from_matrix` and
  `matrix_from_pose7` convert between the two.
- The end-effector (EE) frame is the Panda's grasp target ("TCP", between the fingertips):
  +z is the approach direction, +y the direction the fingers open along.
- An action is a delta pose *in the EE frame*: ``T_world_ee' = T_world_ee @ Δ`` with
  ``Δ = [[R(ω), t], [0, 1]]``, so ``t`` is a translation along the current EE axes and ``ω`` a
  rotation vector (axis × angle) about the EE origin.
"""

from __future__ import annotations

import numpy as np

# Panda hand geometry in the EE (TCP) frame, metres. The TCP sits 0.105 m in front of the hand
# origin, the finger joints 0.0584 m; each finger slides up to 0.04 m along ±y.
_HAND_TO_TCP = 0.105
_FINGER_BASE_Z = 0.0584 - _HAND_TO_TCP
_FINGER_OPEN_Y = 0.04


def gripper_control_points() -> np.ndarray:
    """The 6 control points of the open Panda gripper in the EE frame, shape (6, 3).

    Order: wrist (hand origin), palm centre, left/right finger base, left/right fingertip.
    GA-DDPG's pose loss L_POSE compares these points under a predicted and a target pose.
    """
    return np.array(
        [
            [0.0, 0.0, -_HAND_TO_TCP],
            [0.0, 0.0, _FINGER_BASE_Z],
            [0.0, _FINGER_OPEN_Y, _FINGER_BASE_Z],
            [0.0, -_FINGER_OPEN_Y, _FINGER_BASE_Z],
            [0.0, _FINGER_OPEN_Y, 0.0],
            [0.0, -_FINGER_OPEN_Y, 0.0],
        ]
    )


def gripper_hull_points() -> np.ndarray:
    """Corners (24, 3) of boxes bounding the open gripper's collision meshes, in the EE frame.

    The hand spans x ±0.032, y ±0.104 and 0.039–0.131 m behind the TCP; each finger x ±0.0105,
    |y| 0.04–0.066, from 0.047 m behind to 0.007 m beyond the TCP. Planners use them to keep the
    whole gripper, not just the control points, above the table.
    """
    def corners(xs: tuple[float, ...], ys: tuple[float, ...], zs: tuple[float, ...]
                ) -> list[list[float]]:
        return [[x, y, z] for x in xs for y in ys for z in zs]

    hand = corners((-0.032, 0.032), (-0.104, 0.104), (-0.131, -0.039))
    fingers = corners((-0.0105, 0.0105), (-0.066, -0.04, 0.04, 0.066), (-0.047, 0.007))
    return np.array(hand + fingers)


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix, with ``w >= 0``."""
    m = np.asarray(rot, dtype=float)
    trace = np.trace(m)
    # Branch on the largest diagonal term so the square root never takes a tiny argument.
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    quat = np.array(q)
    quat /= np.linalg.norm(quat)
    return quat if quat[3] >= 0 else -quat


def pose_to_matrix(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """4×4 pose from a position (3,) and a quaternion ``(x, y, z, w)``."""
    mat = np.eye(4)
    mat[:3, :3] = quat_to_matrix(quat)
    mat[:3, 3] = pos
    return mat


def matrix_to_pose(mat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) and quaternion ``(x, y, z, w)`` of a 4×4 pose."""
    return np.array(mat[:3, 3], dtype=float), matrix_to_quat(mat[:3, :3])


def pose7_from_matrix(mat: np.ndarray) -> np.ndarray:
    """7-vector ``(x, y, z, qx, qy, qz, qw)`` of a 4×4 pose."""
    pos, quat = matrix_to_pose(mat)
    return np.concatenate([pos, quat])


def matrix_from_pose7(pose7: np.ndarray) -> np.ndarray:
    """4×4 pose of a 7-vector ``(x, y, z, qx, qy, qz, qw)``."""
    pose7 = np.asarray(pose7, dtype=float)
    return pose_to_matrix(pose7[:3], pose7[3:])


def invert(mat: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4×4 pose (cheaper and exacter than `np.linalg.inv`)."""
    inv = np.eye(4)
    rot_t = mat[:3, :3].T
    inv[:3, :3] = rot_t
    inv[:3, 3] = -rot_t @ mat[:3, 3]
    return inv


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (axis × angle), by Rodrigues' formula."""
    rotvec = np.asarray(rotvec, dtype=float)
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    kx, ky, kz = rotvec / angle
    k = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def matrix_to_rotvec(rot: np.ndarray) -> np.ndarray:
    """Rotation vector (axis × angle, angle in [0, π]) of a rotation matrix."""
    # Going through the quaternion stays accurate near 0 and π, where the trace formula is not.
    x, y, z, w = matrix_to_quat(rot)
    sin_half = float(np.sqrt(x * x + y * y + z * z))
    if sin_half < 1e-12:
        return np.zeros(3)
    angle = 2.0 * np.arctan2(sin_half, w)
    return np.array([x, y, z]) / sin_half * angle


def rotation_angle(rot: np.ndarray) -> float:
    """Angle (rad) of a rotation matrix, in [0, π]."""
    return float(np.linalg.norm(matrix_to_rotvec(rot)))


def delta_matrix(translation: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """The delta pose ``Δ = [[R(ω), t], [0, 1]]`` that an action applies in the EE frame."""
    mat = np.eye(4)
    mat[:3, :3] = rotvec_to_matrix(rotvec)
    mat[:3, 3] = translation
    return mat


def delta_to_raw_action(delta: np.ndarray, max_translation: float, max_rotation: float
                        ) -> np.ndarray:
    """The unbounded action (6,) whose scaling gives exactly the delta pose ``delta``."""
    return np.concatenate([delta[:3, 3] / max_translation,
                           matrix_to_rotvec(delta[:3, :3]) / max_rotation])


def delta_to_action(delta: np.ndarray, max_translation: float, max_rotation: float) -> np.ndarray:
    """Normalised action (6,) in [-1, 1] that best realises the EE-frame delta pose ``delta``.

    Translation and rotation are scaled down *together* when any component exceeds its bound,
    so a clipped action still points along the straight line (and geodesic) to the target.
    """
    raw = delta_to_raw_action(delta, max_translation, max_rotation)
    peak = float(np.max(np.abs(raw)))
    return raw / peak if peak > 1.0 else raw


def action_to_delta(action: np.ndarray, max_translation: float, max_rotation: float) -> np.ndarray:
    """EE-frame delta pose (4, 4) commanded by a normalised action (6,) (clipped to [-1, 1])."""
    action = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
    return delta_matrix(action[:3] * max_translation, action[3:] * max_rotation)


def transform_points(mat: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4×4 pose to points (N, 3)."""
    return points @ mat[:3, :3].T + mat[:3, 3]


def control_point_distance(mat_a: np.ndarray, mat_b: np.ndarray) -> float:
    """Mean L1 distance between the gripper control points placed at two poses (GA-DDPG's
    L_POSE for a single pair). Both poses must be expressed in the same frame."""
    points = gripper_control_points()
    diff = transform_points(mat_a, points) - transform_points(mat_b, points)
    return float(np.abs(diff).sum(axis=1).mean())


def control_point_rms(pose: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Root-mean-square distance (G,) between the control points at ``pose`` (4, 4) and at each
    of ``poses`` (G, 4, 4), all in one frame: how the expert ranks grasps by nearness.

    Not the mean L1 distance of L_POSE (`control_point_distance`): from afar that ties a grasp
    with its finger-swapped twin (per coordinate, |d + s| + |d − s| = 2|d| whenever |s| ≤ |d|,
    s the fingers' offset from their centre), so the choice between the two ways of turning
    the wrist, up to 180° apart, would be a coin toss no policy can predict from its point
    cloud. The mean squared distances of twins differ by 16 s_pose · s_grasp / 6 (8 s · s for
    each finger pair, base and tip): the twin whose fingers already open the EE's way is
    nearer.
    """
    points = gripper_control_points()
    at_pose = transform_points(pose, points)
    at_poses = np.einsum("gij,pj->gpi", poses[:, :3, :3], points) + poses[:, None, :3, 3]
    return np.sqrt(np.square(at_poses - at_pose).sum(axis=2).mean(axis=1))


def frame_from_z_axis(z_axis: np.ndarray, y_hint: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) whose z column is ``z_axis`` and whose y column is as close to
    ``y_hint`` as orthogonality allows (``y_hint`` must not be parallel to ``z_axis``)."""
    z = np.asarray(z_axis, dtype=float) / np.linalg.norm(z_axis)
    y = np.asarray(y_hint, dtype=float) - np.dot(y_hint, z) * z
    y /= np.linalg.norm(y)
    return np.column_stack([np.cross(y, z), y, z])


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Keep the first point of every occupied ``voxel``-sized cube (deterministic order)."""
    if len(points) == 0:
        return points
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]
