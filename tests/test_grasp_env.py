"""Tests of `tdrl/PandaGrasp-v0`: spaces, frames, aggregation, seeding, control, reward, splits."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator

import numpy as np
import pytest

pytest.importorskip("pybullet")

from gymnasium.utils.env_checker import check_env

from tdrl.envs.grasp import geometry as geo
from tdrl.envs.grasp.env import GraspConfig, PandaGraspEnv
from tdrl.envs.grasp.objects import SPLITS, object_split


@pytest.fixture
def env() -> Iterator[PandaGraspEnv]:
    env = PandaGraspEnv(num_points=256, include_gripper_points=True, render_mode="rgb_array")
    yield env
    env.close()


# ----- pose math -----
def test_rotvec_and_pose7_round_trips() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        rotvec = rng.normal(size=3)
        rotvec *= rng.uniform(0.0, np.pi - 1e-3) / np.linalg.norm(rotvec)
        rot = geo.rotvec_to_matrix(rotvec)
        np.testing.assert_allclose(geo.matrix_to_rotvec(rot), rotvec, atol=1e-9)
        mat = geo.delta_matrix(rng.normal(size=3), rotvec)
        np.testing.assert_allclose(geo.matrix_from_pose7(geo.pose7_from_matrix(mat)), mat,
                                   atol=1e-12)
        np.testing.assert_allclose(geo.invert(mat) @ mat, np.eye(4), atol=1e-12)


def test_action_delta_round_trip_and_clipping() -> None:
    action = np.array([0.5, -1.0, 0.2, 0.1, 0.0, -0.7])
    delta = geo.action_to_delta(action, 0.03, np.deg2rad(15))
    np.testing.assert_allclose(delta[:3, 3], [0.015, -0.03, 0.006])
    np.testing.assert_allclose(geo.delta_to_action(delta, 0.03, np.deg2rad(15)), action, atol=1e-9)
    # A delta beyond the bounds scales down as a whole, keeping its direction.
    far = geo.delta_matrix(np.array([0.3, 0.0, 0.1]), np.zeros(3))
    np.testing.assert_allclose(geo.delta_to_action(far, 0.03, 0.26), [1, 0, 1 / 3, 0, 0, 0])


def test_control_points_and_distance() -> None:
    points = geo.gripper_control_points()
    assert points.shape == (6, 3)
    assert np.ptp(points[:, 1]) == pytest.approx(0.08)  # the open fingers are 8 cm apart
    pose = geo.delta_matrix(np.array([0.02, 0.0, 0.0]), np.zeros(3))
    assert geo.control_point_distance(np.eye(4), np.eye(4)) == 0.0
    assert geo.control_point_distance(np.eye(4), pose) == pytest.approx(0.02)


# ----- the environment -----
def test_spaces_shapes_dtypes_and_time(env: PandaGraspEnv) -> None:
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["points"].shape == (256, 3) and obs["points"].dtype == np.float32
    assert obs["gripper_points"].shape == (6, 3)
    assert obs["time_left"][0] == pytest.approx(1.0)
    assert set(obs) == {"points", "time_left", "gripper_points"}  # nothing privileged
    assert info["success"] is False
    obs, reward, terminated, truncated, info = env.step(np.zeros(6, np.float32))
    assert env.observation_space.contains(obs)
    assert obs["time_left"][0] == pytest.approx(1.0 - 1.0 / env.config.horizon)
    assert (reward, terminated, truncated, info["success"]) == (0.0, False, False, False)


def test_passes_gymnasium_env_checker() -> None:
    env = PandaGraspEnv(num_points=64, horizon=3)
    check_env(env, skip_render_check=True)
    env.close()


def test_render_rgb_array(env: PandaGraspEnv) -> None:
    env.reset(seed=1)
    frame = env.render()
    assert frame is not None and frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    assert frame.std() > 5.0  # an actual picture, not a blank buffer


def test_points_are_object_points_in_ee_frame(env: PandaGraspEnv) -> None:
    obs, _ = env.reset(seed=2)
    world = geo.transform_points(env.ee_pose(), obs["points"].astype(float))
    lo, hi = env.scene.bullet.getAABB(env.scene.object)
    assert np.all(world > np.array(lo) - 0.01) and np.all(world < np.array(hi) + 0.01)
    # Every observed point is one of the accumulated world points, re-expressed.
    stored = env.world_points()
    gap = np.linalg.norm(world[:, None, :] - stored[None, :, :], axis=2).min(axis=1)
    assert gap.max() < 1e-5
    # The object lies ahead of the gripper (+z of the EE frame) at the start.
    assert np.median(obs["points"][:, 2]) > 0.1


def test_aggregation_keeps_old_points_and_grows(env: PandaGraspEnv) -> None:
    env.reset(seed=3)
    before = env.world_points()
    for _ in range(4):
        env.step(np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0], np.float32))  # towards the object
    after = env.world_points()
    assert len(after) > len(before)
    gap = np.linalg.norm(before[:, None, :] - after[None, :, :], axis=2).min(axis=1)
    assert gap.max() == 0.0  # world-frame accumulation never drops a kept point


def test_same_seed_same_episode() -> None:
    actions = np.random.default_rng(0).uniform(-1, 1, (3, 6)).astype(np.float32)
    runs = []
    for history in ([], [11, 12]):
        env = PandaGraspEnv(num_points=128, horizon=4)
        for other in history:  # whole episodes, close-and-lift included, must not matter
            env.reset(seed=other)
            while not env.step(np.array([0, 0, 1, 0, 0, 0], np.float32))[2]:
                pass
        obs, info = env.reset(seed=5)
        trace = [info["object"], env.ee_pose(), obs["points"]]
        for action in actions:
            trace.append(env.step(action)[0]["points"])
        runs.append(trace)
        env.close()
    first, second = runs
    assert first[0] == second[0]
    for a, b in zip(first[1:], second[1:], strict=True):
        np.testing.assert_array_equal(a, b)


def test_action_moves_ee_by_commanded_delta(env: PandaGraspEnv) -> None:
    env.reset(seed=4)
    # Retreating moves keep the gripper away from the object, so only IK and tracking err.
    for action in ([0.0, 0.0, -1.0, 0.0, 0.0, 0.0], [1.0, 0.0, -0.5, 0.0, 0.0, 0.0],
                   [0.0, 0.0, -0.2, 0.0, 0.0, 1.0], [0.0, 0.0, -0.2, 0.8, -0.6, 0.0]):
        want = env.ee_pose() @ geo.action_to_delta(np.array(action), 0.03, env.max_rotation)
        env.step(np.array(action, np.float32))
        got = env.ee_pose()
        assert np.linalg.norm(got[:3, 3] - want[:3, 3]) < 0.006
        assert geo.rotation_angle(got[:3, :3].T @ want[:3, :3]) < np.deg2rad(2.0)


@pytest.mark.parametrize(("rise", "reward"), [(0.09, 1.0), (0.07, 0.0)])
def test_reward_is_one_iff_lifted_more_than_8cm(rise: float, reward: float) -> None:
    env = PandaGraspEnv(num_points=32, horizon=3)
    env.reset(seed=0)
    env.scene.close_and_lift = lambda: rise  # the lift outcome is what is under test
    for t in range(1, 4):
        _, r, terminated, truncated, info = env.step(np.zeros(6, np.float32))
        if t < 3:
            assert (r, terminated, info["success"]) == (0.0, False, False)
    # Reaching T ends the attempt by the task's rules: terminated, never truncated.
    assert (r, terminated, truncated, info["success"]) == (reward, True, False, reward == 1.0)
    env.close()


def test_real_grasp_attempt_reports_rise() -> None:
    env = PandaGraspEnv(num_points=32, horizon=1)
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.zeros(6, np.float32))
    # Closing 20+ cm above the object grasps nothing: the attempt runs and fails.
    assert terminated and reward == 0.0 and info["success"] is False
    env.close()


def test_splits_are_disjoint_and_sized() -> None:
    names = {split: {o.name for o in object_split(split)} for split in SPLITS}
    urdfs = {split: {o.urdf for o in object_split(split)} for split in SPLITS}
    assert (len(names["train"]), len(names["test"])) == (800, 200)
    for a in SPLITS:
        for b in SPLITS:
            if a < b:
                assert not names[a] & names[b] and not urdfs[a] & urdfs[b]
    with pytest.raises(ValueError, match="split"):
        GraspConfig(split="val")


def test_package_and_cli_import_without_pybullet() -> None:
    # `tdrl` must stay importable (and fast) where pybullet is absent: only env/expert load it.
    code = ("import sys; import tdrl.envs.grasp, tdrl.envs.grasp.cli, tdrl.envs.grasp.geometry, "
            "tdrl.envs.grasp.objects; print('pybullet' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert out.stdout.strip() == "False"


def test_collision_visual_urdf_points_at_this_installs_meshes():
    """The cached URDF copy holds absolute mesh paths: they must exist for this pybullet_data."""
    import re
    from pathlib import Path

    from tdrl.envs.grasp.env import _panda_urdf_with_collision_visuals
    from tdrl.envs.grasp.objects import data_path

    text = Path(_panda_urdf_with_collision_visuals(data_path())).read_text()
    meshes = re.findall(r'filename="([^"]+)"', text)
    assert meshes and all(Path(m).is_file() for m in meshes)
    assert all(m.startswith(data_path()) for m in meshes)
