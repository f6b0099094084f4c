"""Moving objects (``motion="handover"``) and the expert's ``replan="always" | "never"``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tdrl.envs.grasp import geometry as geo
from tdrl.envs.grasp.motion import HandoverConfig, HandoverMotion, _min_jerk

DT = 1.0 / 240.0  # one physics step
STEP = 24 * DT  # one agent step


# ----- the trajectory model (no simulator) -----
def test_min_jerk_profile_hand_values() -> None:
    # s(τ) = 10τ³ − 15τ⁴ + 6τ⁵: s(½) = 10/8 − 15/16 + 6/32 = ½, s'(½) = 30/4 − 60/8 + 30/16
    assert _min_jerk(0.5) == pytest.approx((0.5, 1.875))
    assert _min_jerk(0.0) == (0.0, 0.0)
    assert _min_jerk(1.0) == pytest.approx((1.0, 0.0))
    assert _min_jerk(2.0) == pytest.approx((1.0, 0.0))  # clipped: at rest past the end


def test_same_seed_same_trajectory_different_seed_different() -> None:
    cfg = HandoverConfig()
    a = HandoverMotion(cfg, np.random.default_rng(5))
    b = HandoverMotion(cfg, np.random.default_rng(5))
    c = HandoverMotion(cfg, np.random.default_rng(6))
    np.testing.assert_array_equal(a.knots, b.knots)
    np.testing.assert_array_equal(a.times, b.times)
    assert a.knots.shape != c.knots.shape or not np.allclose(a.knots, c.knots)
    assert not np.allclose(a.offset(1.0)[0], c.offset(1.0)[0])


def test_offset_midway_through_a_segment() -> None:
    motion = HandoverMotion(HandoverConfig(pause_prob=0.0), np.random.default_rng(0))
    t0, t1 = motion.times[:2]
    k0, k1 = motion.knots[:2]
    offset, rate = motion.offset((t0 + t1) / 2)
    np.testing.assert_allclose(offset, (k0 + k1) / 2)
    np.testing.assert_allclose(rate, 1.875 * (k1 - k0) / (t1 - t0))
    np.testing.assert_array_equal(motion.offset(0.0)[0], np.zeros(4))  # starts where it rests
    np.testing.assert_array_equal(motion.offset(0.0)[1], np.zeros(4))  # and at rest


@pytest.mark.parametrize("seed", range(40))
def test_trajectory_stays_within_documented_bounds(seed: int) -> None:
    cfg = HandoverConfig()
    motion = HandoverMotion(cfg, np.random.default_rng(seed))
    t = np.arange(0.0, cfg.duration_s, DT)
    offsets = np.array([motion.offset(x)[0] for x in t])
    assert motion.times[-1] >= cfg.duration_s
    assert np.linalg.norm(offsets[:, :2], axis=1).max() <= cfg.reach + 1e-9
    assert offsets[:, 2].min() >= cfg.lift[0] - 1e-9 and offsets[:, 2].max() <= cfg.lift[1] + 1e-9
    assert np.abs(offsets[:, 3]).max() <= np.deg2rad(cfg.yaw_deg) + 1e-9
    speed = np.linalg.norm(np.diff(offsets[:, :3], axis=0), axis=1) / DT
    assert speed.max() <= cfg.max_speed + 1e-3  # 9.4 cm/s
    assert np.abs(np.diff(offsets[:, 3])).max() / DT <= cfg.max_turn_rate + 1e-3
    # hand-like, not a nudge: within the 2.5 s episode the object travels several cm
    path = speed[: int(2.5 / DT)].sum() * DT
    assert path > 0.03, f"seed {seed}: the object moved only {100 * path:.1f} cm"


def test_reported_velocity_is_the_derivative_of_the_pose() -> None:
    motion = HandoverMotion(HandoverConfig(), np.random.default_rng(2))
    start = np.eye(4)
    start[:3, 3] = (0.5, 0.05, 0.02)
    start[:3, :3] = geo.rotvec_to_matrix(np.array([0.0, 0.0, 0.4]))
    centre = np.array([0.52, 0.04, 0.03])
    t, h = 0.8, 1e-6
    pose, linear, angular = motion.pose(start, centre, t)
    later = motion.pose(start, centre, t + h)[0]
    np.testing.assert_allclose(linear, (later[:3, 3] - pose[:3, 3]) / h, atol=1e-5)
    yaw_rate = geo.matrix_to_rotvec(later[:3, :3] @ pose[:3, :3].T)[2] / h
    np.testing.assert_allclose(angular, [0.0, 0.0, yaw_rate], atol=1e-5)


def test_bad_handover_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="speed"):
        HandoverConfig(speed=(0.05, 0.02))
    with pytest.raises(ValueError, match="reach"):
        HandoverConfig(reach=0.5)


# ----- in the simulator -----
pytest.importorskip("pybullet")

from tdrl.envs.grasp.env import GraspConfig, PandaGraspEnv  # noqa: E402
from tdrl.envs.grasp.expert import ExpertConfig, GraspExpert  # noqa: E402

STILL = np.zeros(6, np.float32)


def _poses(env: PandaGraspEnv, seed: int, steps: int) -> list[np.ndarray]:
    env.reset(seed=seed)
    poses = [env.object_pose()]
    for _ in range(steps):
        env.step(STILL)
        poses.append(env.object_pose())
    return poses


def test_carried_object_follows_its_seeded_trajectory() -> None:
    env = PandaGraspEnv(num_points=64, motion="handover")
    try:
        first = _poses(env, 11, 6)
        motion = env.scene.motion
        assert motion is not None and env.scene.carried
        for k, pose in enumerate(first):
            np.testing.assert_allclose(pose, env.scene.carried_pose(k * STEP), atol=1e-6)
        assert np.linalg.norm(first[-1][:3, 3] - first[0][:3, 3]) > 0.01  # it did move
        again = _poses(env, 11, 6)
        np.testing.assert_allclose(np.array(again), np.array(first), atol=1e-9)
        other = _poses(env, 12, 6)
        assert not np.allclose(np.array(other)[1:, :3, 3] - other[0][:3, 3],
                               np.array(first)[1:, :3, 3] - first[0][:3, 3], atol=1e-3)
    finally:
        env.close()


def test_handover_draws_after_the_scene_so_the_episode_start_is_the_static_one() -> None:
    moving, still = PandaGraspEnv(num_points=64, motion="handover"), PandaGraspEnv(num_points=64)
    try:
        obs_m, info_m = moving.reset(seed=4)
        obs_s, info_s = still.reset(seed=4)
        assert info_m["object"] == info_s["object"]
        # the same cloud was seen (its resampling draws after the trajectory, so it differs)
        np.testing.assert_array_equal(moving.world_points(), still.world_points())
        assert obs_m["points"].shape == obs_s["points"].shape
        np.testing.assert_allclose(moving.object_pose(), still.object_pose(), atol=1e-12)
        np.testing.assert_allclose(moving.ee_pose(), still.ee_pose(), atol=1e-12)
        assert not still.scene.carried and still.scene.motion is None
    finally:
        moving.close()
        still.close()


def test_motion_none_replays_the_episode_recorded_before_motion_existed() -> None:
    # Values printed by the env at commit 1292d15 (before `motion`) for this exact script.
    env = PandaGraspEnv(num_points=256, include_gripper_points=True)
    try:
        env.reset(seed=3)
        action = np.array([0.2, -0.1, 0.8, 0.05, 0.0, -0.1], np.float32)
        for _ in range(4):
            obs, _, _, _, info = env.step(action)
        np.testing.assert_allclose(env.object_pose()[:3, 3],
                                   [0.6102860272, 0.0245874525, 0.0087260907], atol=1e-9)
        np.testing.assert_allclose(env.ee_pose()[:3, 3],
                                   [0.5467717052, -0.0072485004, 0.099575825], atol=1e-9)
        assert float(obs["points"].astype(np.float64).sum()) == pytest.approx(32.72976789419772,
                                                                               abs=1e-6)
        assert info == {"success": False, "object": "random_649", "num_world_points": 103}
    finally:
        env.close()


def test_object_is_released_when_the_fingers_close_and_then_falls() -> None:
    env = PandaGraspEnv(num_points=64, motion="handover", horizon=15)
    release_t = 15 * STEP + 72 * DT  # the horizon, then the fingers take 0.3 s to close
    try:
        for seed in range(30):  # a seed whose hand holds the object ≥ 2 cm up at the release
            env.reset(seed=seed)
            assert env.scene.motion is not None
            if env.scene.motion.offset(release_t)[0][2] > 0.02:
                break
        else:
            pytest.fail("no seed lifts the object 2 cm at the release")
        rest_z = env.object_pose()[2, 3]
        for _ in range(14):
            env.step(STILL)
        held = env.scene.carried_pose(release_t)
        _, reward, terminated, _, info = env.step(STILL)  # t = T: close (on air) and lift
        assert terminated and reward == 0.0 and not info["success"]
        assert not env.scene.carried and env.scene.motion is None
        # it fell from the hand's height back onto the table, as physics wants
        assert held[2, 3] > rest_z + 0.02
        assert env.object_pose()[2, 3] == pytest.approx(rest_z, abs=0.01)
        lo, _ = env.scene.bullet.getAABB(env.scene.object)
        assert lo[2] < 0.01
    finally:
        env.close()


def _run(env: PandaGraspEnv, expert: GraspExpert, seed: int) -> tuple[bool, list[np.ndarray]]:
    """An expert episode: success and the world pose of the grasp it aimed at, per step."""
    env.reset(seed=seed)
    chosen = []
    done, info = False, {}
    while not done:
        action = expert.action()
        chosen.append(expert.chosen_grasp())
        _, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    return bool(info["success"]), chosen


def test_replan_never_keeps_the_reset_time_plan_while_the_object_moves() -> None:
    env = PandaGraspEnv(num_points=64, motion="handover", split="test")
    never, always = GraspExpert(env, ExpertConfig(replan="never")), GraspExpert(env)
    try:
        seed = 10003  # a held-out episode where the hand moves the object ≈ 6 cm
        env.reset(seed=seed)
        start_obj = env.object_pose()
        plan = never.chosen_grasp()
        target = env.ee_pose() @ never.target_pose()  # pre-grasp, in the world
        for _ in range(8):
            env.step(never.action())
            np.testing.assert_array_equal(never.chosen_grasp(), plan)
            np.testing.assert_allclose(env.ee_pose() @ never.target_pose(), target, atol=1e-9)
        assert np.linalg.norm(env.object_pose()[:3, 3] - start_obj[:3, 3]) > 0.02
        # the closed-loop expert asked about the same state aims at where the object is now
        follow = always.chosen_grasp()
        assert np.linalg.norm(follow[:3, 3] - plan[:3, 3]) > 0.02
    finally:
        env.close()


def test_closed_loop_expert_aims_where_the_carried_object_will_be() -> None:
    env = PandaGraspEnv(num_points=64, motion="handover", split="test")
    expert = GraspExpert(env)
    try:
        env.reset(seed=10003)
        expert.chosen_grasp()  # the grasp set, made at the resting pose
        for _ in range(8):
            env.step(expert.action())
        now = env.object_pose()
        grasps = expert.grasp_set()
        assert not np.allclose(grasps, now @ expert._grasps_obj)
        # one agent step (24 physics steps at 240 Hz) of the hand's velocity ahead
        linear, _ = env.scene.bullet.getBaseVelocity(env.scene.object)
        ahead = now.copy()
        ahead[:3, 3] += 0.1 * np.asarray(linear)
        np.testing.assert_allclose(grasps, ahead @ expert._grasps_obj, atol=1e-9)
        assert np.linalg.norm(linear) > 0.01
    finally:
        env.close()


def test_closed_loop_expert_resynthesises_once_the_hand_lifts_the_object() -> None:
    env = PandaGraspEnv(num_points=64, motion="handover", split="test")
    expert = GraspExpert(env)
    try:
        for seed in range(10000, 10030):  # an episode whose hand lifts the object > 1 cm
            env.reset(seed=seed)
            assert env.scene.motion is not None
            if env.scene.motion.offset(0.8)[0][2] > 0.015:
                break
        expert.chosen_grasp()
        planned_at = expert._plan_pose[2, 3]
        for _ in range(8):
            env.step(expert.action())
        expert.chosen_grasp()
        assert abs(env.object_pose()[2, 3] - planned_at) > 0.01
        assert abs(expert._plan_pose[2, 3] - env.object_pose()[2, 3]) <= 0.01  # made anew
    finally:
        env.close()


def test_open_loop_expert_misses_a_handed_over_object_the_closed_loop_one_grasps() -> None:
    env = PandaGraspEnv(num_points=64, motion="handover", split="test")
    try:
        seed = 10003
        ok_never, plans = _run(env, GraspExpert(env, ExpertConfig(replan="never")), seed)
        ok_always, follows = _run(env, GraspExpert(env), seed)
        assert not ok_never and ok_always
        assert all(np.array_equal(p, plans[0]) for p in plans)
        assert np.linalg.norm(follows[-1][:3, 3] - follows[0][:3, 3]) > 0.02
    finally:
        env.close()


def test_replan_never_on_a_resting_object_is_the_closed_loop_expert() -> None:
    # nothing moves, so planning once or every step aims at the same grasp
    env = PandaGraspEnv(num_points=64, split="test")
    try:
        ok_never, plans = _run(env, GraspExpert(env, ExpertConfig(replan="never")), 10001)
        ok_always, follows = _run(env, GraspExpert(env), 10001)
        assert ok_never and ok_always
        np.testing.assert_allclose(plans[0], follows[0], atol=1e-9)
    finally:
        env.close()


def test_handover_env_passes_the_gymnasium_checker() -> None:
    from gymnasium.utils.env_checker import check_env

    env = PandaGraspEnv(num_points=32, motion="handover")
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


def test_bad_motion_and_replan_are_refused() -> None:
    with pytest.raises(ValueError, match="motion='shake' is unknown"):
        GraspConfig(motion="shake")
    with pytest.raises(ValueError, match="replan='sometimes' is unknown"):
        ExpertConfig(replan="sometimes")  # type: ignore[arg-type]


# ----- the command line -----
def test_cli_expert_with_handover_and_open_loop(capsys: pytest.CaptureFixture[str]) -> None:
    from tdrl.envs.grasp.cli import main

    assert main(["expert", "--split", "test", "--episodes", "1", "--seed", "10003",
                 "--env-kwargs", "motion=handover", "--replan", "never", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["replan"] == "never" and result["env_kwargs"]["motion"] == "handover"
    assert result["successes"] == [False]  # the open-loop miss of the test above


@pytest.mark.parametrize(("argv", "words"), [
    (["--env-kwargs", "motion=shake"], "motion='shake' is unknown"),
    (["--env-kwargs", "wobble=1"], "unexpected keyword argument 'wobble'"),
    (["--replan", "sometimes"], "unknown --replan 'sometimes'"),
])
def test_cli_bad_scenario_flags_are_one_line_errors(argv: list[str], words: str,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from tdrl.envs.grasp.cli import main

    assert main(["expert", "--episodes", "1", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err


def test_cli_collect_with_handover_writes_a_dataset(tmp_path, capsys) -> None:
    from tdrl.envs.grasp.cli import main
    from tdrl.envs.grasp.collect import load_demonstrations

    out = tmp_path / "moving.npz"
    assert main(["collect", "--episodes", "1", "--seed", "10003", "--split", "test",
                 "--num-points", "32", "--env-kwargs", "motion=handover", "--replan", "never",
                 "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["success_rate"] == 0.0  # the open-loop miss
    data = load_demonstrations(out)
    assert data["points"].shape[1:] == (32, 3)
    assert data["episode_seed"].tolist() == [10003]


def test_collect_demonstrations_takes_env_kwargs_and_the_expert_config() -> None:
    from tdrl.envs.grasp.collect import collect_demonstrations
    from tdrl.envs.grasp.expert import ExpertConfig

    moving = {"motion": "handover", "num_points": 32}
    never = collect_demonstrations(1, "test", 10003, env_kwargs=moving,
                                   expert=ExpertConfig(replan="never"), progress=False)
    always = collect_demonstrations(1, "test", 10003, env_kwargs=moving, progress=False)
    # the open-loop miss and the closed-loop grasp of the episode above, on a moving object
    assert never["episode_success"].tolist() == [False]
    assert always["episode_success"].tolist() == [True]
    assert always["points"].shape[1:] == (32, 3) and always["episode_seed"].tolist() == [10003]
    with pytest.raises(ValueError, match="split"):
        collect_demonstrations(1, "test", env_kwargs={"split": "train"}, progress=False)


def test_motion_prob_mixes_carried_and_resting_objects_per_episode() -> None:
    env = PandaGraspEnv(num_points=16, motion="handover", motion_prob=0.5, split="test")
    try:
        carried = []
        for seed in range(10000, 10012):
            env.reset(seed=seed)
            carried.append(env.scene.carried)
        env.reset(seed=10000)
        assert env.scene.carried == carried[0]  # the coin is part of the seeded episode
        assert 0 < sum(carried) < len(carried)
    finally:
        env.close()
    with pytest.raises(ValueError, match="motion_prob"):
        PandaGraspEnv(motion="handover", motion_prob=1.5)


def test_dagger_labels_of_ga_ddpg_follow_the_current_pose_of_a_moving_object() -> None:
    from tdrl.algos.ga_ddpg import Config
    from tdrl.envs.grasp.expert import DartNoise
    from tdrl.grasp_data import rollout

    env = PandaGraspEnv(num_points=16, motion="handover", split="test")
    expert = GraspExpert(env, Config(expert_tilts_deg=(0.0,)).expert_config())  # training's
    seen: list[tuple[np.ndarray, np.ndarray]] = []

    def learner(obs: dict[str, np.ndarray]) -> np.ndarray:
        # called in the state the labels were just computed for: where the carried object is
        # now, one step of its velocity ahead, and the expert's grasps in its frame
        linear, _ = env.scene.bullet.getBaseVelocity(env.scene.object)
        ahead = env.object_pose()
        ahead[:3, 3] += 0.1 * np.asarray(linear)
        seen.append((ahead, expert._grasps_obj.copy()))
        return np.zeros(6, np.float32)  # the learner stays put while the hand moves

    try:
        ep = rollout(env, expert, 10003, np.random.default_rng(0), learner, DartNoise(), True,
                     False)
    finally:
        env.close()
    world_goals = [pose @ goal for pose, goal in zip(ep.ee_pose, ep.goal, strict=True)]
    for world_goal, (ahead, grasps_obj) in zip(world_goals, seen, strict=True):
        # g*_t is one of the grasps of the object *at step t*, not of its pose at reset
        err = np.abs(geo.invert(ahead) @ world_goal - grasps_obj).max(axis=(1, 2)).min()
        assert err < 1e-9
    assert np.linalg.norm(world_goals[-1][:3, 3] - world_goals[0][:3, 3]) > 0.02
    assert all(a is not None for a in ep.expert_act)  # every learner step has a DAgger label


def test_cloud_memory_leaves_no_trail_of_a_moving_object() -> None:
    trails = {}
    for memory in (0, 1):
        env = PandaGraspEnv(num_points=64, motion="handover", split="test", cloud_memory=memory)
        try:
            env.reset(seed=10003)
            for _ in range(10):
                env.step(np.zeros(6, np.float32))  # the gripper waits while the hand moves
            cloud = env.world_points()
            # memory 1: the cloud is the latest frame alone, all of it on the object as it is now
            latest = geo.voxel_downsample(env.scene.camera_object_points(), env.config.voxel_size)
            lo, hi = env.scene.bullet.getAABB(env.scene.object)
            off = np.maximum(np.maximum(np.array(lo) - cloud, cloud - np.array(hi)), 0.0)
            trails[memory] = float((np.linalg.norm(off, axis=1) > 0.01).mean())
            if memory == 1:
                np.testing.assert_array_equal(cloud, latest)
        finally:
            env.close()
    assert trails[1] == 0.0 and trails[0] > 0.1  # accumulated: points where the object was
    with pytest.raises(ValueError, match="cloud_memory"):
        GraspConfig(cloud_memory=-1)
