"""The batched torch pose math agrees with geometry.py's NumPy functions (and the expert's
approach target) to 1e-6, and stays differentiable where GA-DDPG's losses need it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tdrl.envs.grasp import geometry as geo
from tdrl.envs.grasp import geometry_torch as gt
from tdrl.envs.grasp.expert import ExpertConfig, approach_target, in_corridor

CFG = ExpertConfig()  # standoff 8 cm, corridor 1.5 cm and 10°
MAX_T, MAX_R = 0.03, math.radians(15)


def _random_poses(n: int, seed: int, scale: float = 0.06) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    for p in poses:
        p[:3, :3] = geo.rotvec_to_matrix(rng.normal(scale=0.8, size=3))
        p[:3, 3] = rng.normal(scale=scale, size=3)
    return poses


def _goal(ee_in_grasp_xyz: tuple[float, float, float], tilt_deg: float = 0.0) -> np.ndarray:
    """g = T_ee⁻¹ T_grasp for an EE at this position of the grasp frame, tilted about x."""
    t_grasp_ee = np.eye(4)
    t_grasp_ee[:3, :3] = geo.rotvec_to_matrix(np.array([math.radians(tilt_deg), 0.0, 0.0]))
    t_grasp_ee[:3, 3] = ee_in_grasp_xyz
    return geo.invert(t_grasp_ee)


def _goals() -> np.ndarray:
    """Goals in, beside, behind and past the approach corridor, then random ones around it."""
    fixed = [_goal((0.004, -0.003, -0.05)), _goal((0.0, 0.0, -0.2)), _goal((0.0, 0.0, 0.02)),
             _goal((0.03, 0.0, -0.04), tilt_deg=30.0), _goal((0.0, 0.0, -0.03), tilt_deg=5.0),
             _goal((0.02, 0.0, -0.03)), _goal((0.0, 0.0, -0.04), tilt_deg=14.0)]
    # just inside and just outside each edge of the corridor: 1.5 cm off the axis, 10°, from
    # 3 cm behind the pre-grasp (standoff 8 cm) to 1 cm past the grasp
    fixed += [_goal(xyz, tilt) for xyz, tilt in (
        ((0.014, 0.0, -0.05), 0.0), ((0.0, 0.016, -0.05), 0.0), ((0.0, 0.0, -0.05), 9.0),
        ((0.0, 0.0, -0.05), 11.0), ((0.0, 0.0, -0.105), 0.0), ((0.0, 0.0, -0.115), 0.0),
        ((0.0, 0.0, 0.005), 0.0), ((0.0, 0.0, 0.015), 0.0))]
    return np.concatenate([np.stack(fixed), _random_poses(40, seed=1)])


def test_rotvec_to_matrix_matches_geometry_and_has_a_finite_gradient_at_zero() -> None:
    w = torch.tensor([[0.3, -0.2, 0.9], [0.0, 0.0, 0.0], [1e-6, 0.0, 0.0], [0.0, 3.0, 0.1]])
    for wi, r in zip(w, gt.rotvec_to_matrix(w), strict=True):
        np.testing.assert_allclose(r.numpy(), geo.rotvec_to_matrix(wi.numpy()), atol=1e-6)
    w.requires_grad_(True)
    gt.rotvec_to_matrix(w).sum().backward()
    assert torch.isfinite(w.grad).all()  # the Taylor branch at θ = 0


def test_matrix_to_rotvec_matches_geometry_also_near_pi() -> None:
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(64, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0.0, np.pi, 56), [0.0, 1e-7, 3.0, 3.1, 3.14, 3.1415,
                                                           np.pi - 1e-6, 2.8]])
    mats = np.stack([geo.rotvec_to_matrix(a * w) for a, w in zip(angles, axes, strict=True)])
    got = gt.matrix_to_rotvec(torch.as_tensor(mats)).numpy()
    for g, m in zip(got, mats, strict=True):  # the same rotation (θ = π has two rotvecs)
        np.testing.assert_allclose(geo.rotvec_to_matrix(g), m, atol=1e-6)
    np.testing.assert_allclose(got[:56], np.stack([geo.matrix_to_rotvec(m) for m in mats[:56]]),
                               atol=1e-6)
    np.testing.assert_allclose(got[:56], angles[:56, None] * axes[:56], atol=1e-6)


def test_rot6d_is_gram_schmidt_of_two_columns() -> None:
    rot = gt.rot6d_to_matrix(torch.tensor([[2.0, 0.0, 0.0, 1.0, 3.0, 0.0]]))[0]
    np.testing.assert_allclose(rot.numpy(), np.eye(3), atol=1e-6)
    # a true rotation's first two columns give that rotation back
    r = torch.as_tensor(geo.rotvec_to_matrix([0.4, 0.5, -0.6]), dtype=torch.float32)
    six = torch.cat([r[:, 0], r[:, 1]])[None]
    np.testing.assert_allclose(gt.rot6d_to_matrix(six)[0].numpy(), r.numpy(), atol=1e-6)
    goal = torch.cat([torch.tensor([[0.1, -0.2, 0.3]]), six], dim=1)  # a goal head's (t, 6D)
    rot_g, t_g = gt.goal_to_pose(goal)
    np.testing.assert_allclose(rot_g[0].numpy(), r.numpy(), atol=1e-6)
    assert t_g[0].tolist() == pytest.approx([0.1, -0.2, 0.3])


def test_action_to_pose_and_delta_to_action_match_geometry() -> None:
    rng = np.random.default_rng(2)
    acts = rng.uniform(-1.0, 1.0, size=(32, 6))
    rot, t = gt.action_to_pose(torch.as_tensor(acts), MAX_T, MAX_R)
    for a, r, ti in zip(acts, rot, t, strict=True):
        delta = geo.action_to_delta(a, MAX_T, MAX_R)
        np.testing.assert_allclose(r.numpy(), delta[:3, :3], atol=1e-6)
        np.testing.assert_allclose(ti.numpy(), delta[:3, 3], atol=1e-6)
    deltas = _random_poses(32, seed=3, scale=0.05)  # many beyond the bounds: scaled down
    want = np.stack([geo.delta_to_action(d, MAX_T, MAX_R) for d in deltas])
    got = gt.delta_to_action(torch.as_tensor(deltas), MAX_T, MAX_R).numpy()
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert (np.abs(want).max(axis=1) > 1.0 - 1e-9).sum() > 10  # the scaling was exercised


def test_corridor_and_approach_target_match_the_expert() -> None:
    goals = _goals()
    inside = gt.in_corridor(torch.as_tensor(goals), CFG).numpy()
    assert inside.tolist() == [in_corridor(g, CFG) for g in goals]
    assert inside.any() and not inside.all()
    got = gt.approach_target(torch.as_tensor(goals), CFG).numpy()
    for g, target in zip(goals, got, strict=True):
        np.testing.assert_allclose(target, approach_target(g, CFG), atol=1e-6)


def test_batched_approach_action_matches_the_experts_label() -> None:
    goals = _goals()
    want = np.stack([geo.delta_to_action(approach_target(g, CFG), MAX_T, MAX_R) for g in goals])
    got = gt.approach_action(torch.as_tensor(goals), CFG, MAX_T, MAX_R).numpy()
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_control_point_distance_and_rms_match_geometry() -> None:
    a, b = _random_poses(16, seed=4), _random_poses(16, seed=5)
    points = gt.gripper_control_points().double()
    ta, tb = torch.as_tensor(a), torch.as_tensor(b)
    got = gt.control_point_distance(ta[:, :3, :3], ta[:, :3, 3], tb[:, :3, :3], tb[:, :3, 3],
                                    points).numpy()
    np.testing.assert_allclose(got, [geo.control_point_distance(x, y) for x, y in
                                     zip(a, b, strict=True)], atol=1e-6)
    rms = gt.control_point_rms(ta[0], tb, points).numpy()
    np.testing.assert_allclose(rms, geo.control_point_rms(a[0], b), atol=1e-6)
    assert gt.control_point_rms(ta[0], ta[:1], points).item() == pytest.approx(0.0, abs=1e-12)
