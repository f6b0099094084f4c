"""Tests of the privileged grasp expert, its labels, DART noise and the ``tdrl grasp`` CLI."""

from __future__ import annotations

import itertools
import json
import time

import numpy as np
import pytest

pytest.importorskip("pybullet")

from tdrl.envs.grasp import geometry as geo
from tdrl.envs.grasp.cli import main
from tdrl.envs.grasp.env import PandaGraspEnv
from tdrl.envs.grasp.expert import (
    DartNoise,
    ExpertConfig,
    GraspExpert,
    run_expert_episodes,
    synthesise_grasps,
)


def _box_surface(size: tuple[float, float, float], n: int = 20) -> np.ndarray:
    """Points on the faces of an axis-aligned box resting on z = 0, centred at x = y = 0."""
    grid = np.linspace(-0.5, 0.5, n)
    u, v = (g.ravel() for g in np.meshgrid(grid, grid))
    faces = []
    for axis in range(3):
        for side in (-0.5, 0.5):
            pts = np.zeros((n * n, 3))
            others = [a for a in range(3) if a != axis]
            pts[:, axis], pts[:, others[0]], pts[:, others[1]] = side, u, v
            faces.append(pts)
    return np.concatenate(faces) * size + [0.0, 0.0, size[2] / 2]


def test_top_grasp_of_a_box_closes_across_its_narrow_side() -> None:
    points = _box_surface((0.09, 0.03, 0.04))
    grasps = synthesise_grasps(points, np.array([[0.0, 0.0, -1.0]]), ExpertConfig())
    assert len(grasps) == 2  # the 9 cm side is too wide; the 3 cm side twice (fingers swapped)
    for grasp in grasps:
        assert abs(grasp[1, 1]) == pytest.approx(1.0, abs=1e-6)  # fingers open along world y
        # 3 cm past the top would put the TCP at z = 1 cm, but the fingertips reach 7 mm past
        # the TCP and must stay 5 mm above the table: backed off to z = 1.2 cm.
        np.testing.assert_allclose(grasp[:3, 3], [0.0, 0.0, 0.012], atol=1e-6)
        lowest = geo.transform_points(grasp, geo.gripper_hull_points())[:, 2].min()
        assert lowest >= 0.005 - 1e-9  # whole gripper above the table
    np.testing.assert_allclose(grasps[0][:3, :2], -grasps[1][:3, :2], atol=1e-12)


def test_grasp_ranking_tells_finger_swapped_twins_apart_from_afar() -> None:
    ee = np.eye(4)
    grasp = np.eye(4)
    grasp[:3, :3] = geo.rotvec_to_matrix(np.array([0.0, 0.0, np.deg2rad(40.0)]))
    grasp[:3, 3] = [0.3, -0.2, 0.5]
    twin = grasp.copy()
    twin[:3, :2] *= -1.0  # rotated π about the approach axis: 220° from the EE
    # mean L1 (L_POSE) ties them from afar: the expert's old ranking, a coin toss
    assert geo.control_point_distance(ee, grasp) == pytest.approx(
        geo.control_point_distance(ee, twin), abs=1e-12)
    rms = geo.control_point_rms(ee, np.stack([grasp, twin]))
    cps = geo.gripper_control_points()
    s = cps[2] - cps[1]  # the left finger's offset from the axis (left base − palm centre)
    # mean squared distances differ by 16 s_ee · s_grasp / 6: 8 s·s per finger pair (base,
    # tip), averaged over the 6 points
    gap = 16.0 * float(s @ (grasp[:3, :3] @ s)) / 6.0
    assert rms[1] ** 2 - rms[0] ** 2 == pytest.approx(gap, rel=1e-9)
    assert rms[0] < rms[1]  # the twin turned the short way round is the nearer
    np.testing.assert_allclose(
        geo.control_point_rms(ee, grasp[None]),
        np.sqrt(np.mean(np.sum((geo.transform_points(grasp, cps) - cps) ** 2, axis=1))),
        rtol=1e-12)


def test_too_wide_objects_get_no_grasp() -> None:
    points = _box_surface((0.12, 0.12, 0.04))
    approaches = np.array([[0.0, 0.0, -1.0], [np.sin(0.5), 0.0, -np.cos(0.5)]])
    assert len(synthesise_grasps(points, approaches, ExpertConfig())) == 0


def test_expert_succeeds_on_fixed_seeds() -> None:
    result = run_expert_episodes("train", episodes=3, seed=0, num_points=64)
    assert result["episodes"] == 3
    assert result["successes"] == [True, True, True]
    assert result["success_rate"] == 1.0


def test_goal_pose_consistent_with_expert_actions() -> None:
    env = PandaGraspEnv(num_points=64)
    expert = GraspExpert(env)
    env.reset(seed=1)
    distances, world_goals = [], []
    terminated = False
    while not terminated:
        goal = expert.goal_pose()
        # goal_pose is the chosen world grasp re-expressed in the current EE frame.
        np.testing.assert_allclose(env.ee_pose() @ goal, expert.chosen_grasp(), atol=1e-9)
        world_goals.append(env.ee_pose() @ goal)
        distances.append(geo.control_point_distance(np.eye(4), goal))
        _, _, terminated, _, info = env.step(expert.action())
    # Until the lift the grasp stays put in the world while the EE closes in on it.
    assert np.linalg.norm(world_goals[0][:3, 3] - world_goals[-1][:3, 3]) < 0.02
    assert distances[-1] < 0.1 * distances[0]
    assert all(b < a + 0.01 for a, b in itertools.pairwise(distances))
    assert info["success"]
    env.close()


def test_action_labels_any_state_quickly() -> None:
    env = PandaGraspEnv(num_points=64)
    expert = GraspExpert(env)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(4):  # a learner wandering off the expert's path (DAgger states)
        env.step(rng.uniform(-1, 1, 6).astype(np.float32))
    expert.action()  # the first call plans the episode's grasp set
    tick = time.perf_counter()
    labels = [expert.action() for _ in range(20)]
    per_call = (time.perf_counter() - tick) / 20
    assert per_call < 0.02  # ≈ 2 ms on an idle core; planning from scratch costs ≈ 30 ms
    label = labels[-1]
    assert label.shape == (6,) and label.dtype == np.float32
    assert np.all(np.abs(label) <= 1.0) and np.abs(label).max() > 0.1
    before = geo.control_point_distance(np.eye(4), expert.goal_pose())
    for _ in range(3):
        env.step(expert.action())
    assert geo.control_point_distance(np.eye(4), expert.goal_pose()) < before
    env.close()


def test_dart_noise_perturbs_within_bounds() -> None:
    rng = np.random.default_rng(0)
    action = np.array([0.9, -0.9, 0.0, 0.5, 0.0, -1.0], np.float32)
    np.testing.assert_array_equal(DartNoise().perturb(action, rng), action)
    noisy = np.stack([DartNoise(sigma=0.3).perturb(action, rng) for _ in range(200)])
    assert np.all(np.abs(noisy) <= 1.0)
    assert 0.15 < np.std(noisy[:, 2]) < 0.45  # unclipped component keeps σ ≈ 0.3
    pushes = np.stack([DartNoise(push_prob=1.0).perturb(action, rng) for _ in range(200)])
    assert abs(pushes.mean()) < 0.1 and np.std(pushes) > 0.5


def test_cli_json_prints_one_object(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["expert", "--episodes", "1", "--split", "shapes", "--num-points", "64",
                 "--json"]) == 0
    out = capsys.readouterr().out.strip()
    assert len(out.splitlines()) == 1
    result = json.loads(out)
    assert result["episodes"] == 1 and 0.0 <= result["success_rate"] <= 1.0
    assert {"mean_steps", "wall_time_s", "steps_per_s"} <= set(result)


@pytest.mark.parametrize(("argv", "word"), [(["--split", "val"], "--split"),
                                             (["--episodes", "0"], "--episodes"),
                                             (["--tilts-deg", "0,x"], "--tilts-deg"),
                                             (["--tilts-deg", "80"], "--tilts-deg")])
def test_cli_user_errors(argv: list[str], word: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["expert", *argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and word in err[0]


def test_cli_bench_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--episodes", "1", "--num-points", "32", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert 1 <= result["steps"] <= 25 and result["steps_per_cpu_s"] > 0


def test_collect_writes_a_loadable_npz_dataset(tmp_path, capsys):
    import json

    from tdrl.envs.grasp.cli import main
    from tdrl.envs.grasp.collect import as_replay_state, load_demonstrations
    from tdrl.replay.grasp import GraspReplay

    out = tmp_path / "demos.npz"
    assert main(["collect", "--episodes", "2", "--split", "train", "--seed", "3",
                 "--num-points", "64", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    data = load_demonstrations(out)
    steps = int(data["episode_length"].sum())
    assert summary["steps"] == steps == len(data["rew"]) and data["points"].shape == (steps, 64, 3)
    assert data["terminated"][data["episode_start"] + data["episode_length"] - 1].all()
    assert data["has_expert"].all() and data["has_goal"].all()  # every expert step is labelled
    assert data["rew"].sum() == data["episode_success"].sum()  # sparse: 1 only on lifted ends
    replay = GraspReplay(steps, 64, False)
    replay.load_state_dict(as_replay_state(data))
    assert len(replay) == steps
    from tdrl.algos.ga_ddpg import load_expert_dataset  # GA-DDPG's --dataset takes the file

    again = GraspReplay(steps, 64, False)
    again.load_state_dict(load_expert_dataset(out))
    assert bool((again.act == replay.act).all())


def test_load_demonstrations_refuses_other_files(tmp_path):
    import numpy as np
    import pytest

    from tdrl.envs.grasp.collect import load_demonstrations
    from tdrl.errors import UserError

    np.savez(tmp_path / "other.npz", x=np.ones(3))
    with pytest.raises(UserError, match="not a tdrl-grasp-demos-v1"):
        load_demonstrations(tmp_path / "other.npz")
    with pytest.raises(UserError, match="does not exist"):
        load_demonstrations(tmp_path / "missing.npz")
    from tdrl.algos.ga_ddpg import load_expert_dataset

    with pytest.raises(UserError, match="does not exist"):
        load_expert_dataset(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(UserError, match="not a readable"):
        load_expert_dataset(tmp_path / "junk.pt")
