"""GA-DDPG's label and loss options: the goal-directed DAgger label (`approach_target`), the
Q-normalised actor term and starting from a checkpoint."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tdrl.algos import ga_ddpg as gd
from tdrl.envs.grasp import geometry as geo
from tdrl.envs.grasp.expert import ExpertConfig, approach_target, in_corridor
from tdrl.replay.grasp import GraspBatch, PointObs

CFG = ExpertConfig()  # standoff 8 cm, corridor 1.5 cm and 10°
MAX_T, MAX_R = 0.03, math.radians(15)


def _goal(ee_in_grasp_xyz: tuple[float, float, float], tilt_deg: float = 0.0) -> np.ndarray:
    """g = T_ee⁻¹ T_grasp for an EE at this position of the grasp frame, tilted about x."""
    t_grasp_ee = np.eye(4)
    t_grasp_ee[:3, :3] = geo.rotvec_to_matrix(np.array([math.radians(tilt_deg), 0.0, 0.0]))
    t_grasp_ee[:3, 3] = ee_in_grasp_xyz
    return geo.invert(t_grasp_ee)


def _expert_label(goal: np.ndarray) -> np.ndarray:
    """The expert's own target (`GraspExpert.target_pose`) for this goal."""
    pre = np.eye(4)
    pre[2, 3] = -CFG.standoff
    return goal if in_corridor(goal, CFG) else goal @ pre


def test_in_corridor_both_labels_head_into_the_grasp() -> None:
    goal = _goal((0.005, 0.0, -0.05), tilt_deg=3.0)
    assert in_corridor(goal, CFG)
    np.testing.assert_allclose(approach_target(goal, CFG), goal)
    np.testing.assert_allclose(_expert_label(goal), goal)


def test_beside_the_axis_the_approach_label_corrects_sideways_instead_of_retreating() -> None:
    # 2 cm beside the axis, 3 cm short of the grasp: the expert backs off 5 cm to the pre-grasp
    goal = _goal((0.02, 0.0, -0.03))
    assert not in_corridor(goal, CFG)
    expert = geo.delta_to_action(_expert_label(goal), MAX_T, MAX_R)
    assert expert[2] < -0.9  # a full step backwards along the approach axis
    target = approach_target(goal, CFG)
    np.testing.assert_allclose(target[:3, 3], [-0.02, 0.0, 0.0], atol=1e-12)  # onto the axis
    np.testing.assert_allclose(target[:3, :3], np.eye(3), atol=1e-12)
    action = geo.delta_to_action(target, MAX_T, MAX_R)
    assert action[2] == pytest.approx(0.0, abs=1e-9) and action[0] < -0.5


def test_misoriented_on_the_axis_the_approach_label_turns_in_place() -> None:
    goal = _goal((0.0, 0.0, -0.04), tilt_deg=14.0)  # outside the 10° corridor
    assert not in_corridor(goal, CFG)
    target = approach_target(goal, CFG)
    np.testing.assert_allclose(target[:3, 3], 0.0, atol=1e-12)  # the EE already is at that depth
    assert geo.rotation_angle(target[:3, :3]) == pytest.approx(math.radians(14.0))


def test_far_behind_or_past_the_grasp_the_target_is_the_pregrasp_or_the_grasp() -> None:
    behind = _goal((0.03, 0.0, -0.15))  # further back than the pre-grasp: both go to it
    np.testing.assert_allclose(approach_target(behind, CFG), _expert_label(behind), atol=1e-12)
    past = _goal((0.02, 0.0, 0.02))  # beyond the grasp: back to it, not 8 cm behind it
    np.testing.assert_allclose(approach_target(past, CFG), past, atol=1e-12)
    assert np.linalg.norm(approach_target(past, CFG)[:3, 3]) < 0.03


def test_label_pose_dispatches_on_a_live_expert() -> None:
    pytest.importorskip("pybullet")
    from tdrl.envs.grasp.env import PandaGraspEnv
    from tdrl.envs.grasp.expert import GraspExpert

    env = PandaGraspEnv(split="test", num_points=32, camera_size=48)
    try:
        env.reset(seed=3)
        expert = GraspExpert(env)
        goal = expert.goal_pose()
        np.testing.assert_allclose(expert.label_pose(goal, "expert"), expert.target_pose(goal))
        np.testing.assert_allclose(expert.label_pose(goal, "approach"),
                                   approach_target(goal, expert.config))
        with pytest.raises(ValueError, match="approach"):
            expert.label_pose(goal, "nearest")  # type: ignore[arg-type]
    finally:
        env.close()


def _batch(b: int = 8, n: int = 10) -> GraspBatch:
    g = torch.Generator().manual_seed(0)
    cps = torch.as_tensor(geo.gripper_control_points(), dtype=torch.float32)

    def obs() -> PointObs:
        return PointObs(0.1 * torch.randn(b, n, 3, generator=g), torch.rand(b, 1, generator=g),
                        cps.expand(b, 6, 3))
    return GraspBatch(obs(), torch.rand(b, 6, generator=g) * 2 - 1, torch.ones(b), obs(),
                      torch.zeros(b), torch.rand(b, 6, generator=g) * 2 - 1, torch.ones(b),
                      torch.eye(4).repeat(b, 1, 1), torch.zeros(b))


def _agent(**kw) -> gd.GADDPG:
    cfg = gd.Config(point_widths=(8, 16), actor_hidden=(16,), critic_hidden=(16,), batch_size=8,
                    expert_episodes=1, policy_delay=1, actor_aux=False, **kw)
    torch.manual_seed(0)
    return gd.GADDPG(cfg, MAX_T, MAX_R)


def _actor_grads(agent: gd.GADDPG, b: GraspBatch, q_scale: float) -> list[torch.Tensor]:
    with torch.no_grad():  # Q's magnitude times q_scale (a reward scale), its shape the same
        for head in agent.critic.q_heads:
            head[-1].weight.mul_(q_scale)
            head[-1].bias.copy_(head[-1].bias * q_scale + 5.0 * q_scale)  # Q > 0 everywhere
    agent.actor_step(b, lam=0.1)
    return [p.grad.clone() for p in agent.actor.parameters() if p.grad is not None]


def test_q_norm_makes_the_actor_step_blind_to_the_scale_of_q() -> None:
    b = _batch()
    small = _actor_grads(_agent(q_norm=True), b, 1.0)
    large = _actor_grads(_agent(q_norm=True), b, 10.0)
    for a, c in zip(small, large, strict=True):
        torch.testing.assert_close(a, c, rtol=1e-4, atol=1e-7)
    plain_small = _actor_grads(_agent(), b, 1.0)
    plain_large = _actor_grads(_agent(), b, 10.0)
    assert not all(torch.allclose(a, c, rtol=1e-2) for a, c in
                   zip(plain_small, plain_large, strict=True))
    # with every Q > 0, mean(Q / mean|Q|) = 1: L_π = (1 − λ) L_BC − λ
    agent = _agent(q_norm=True)
    _actor_grads(agent, b, 1.0)
    info = agent.actor_step(b, lam=0.1)
    assert float(info["loss/pi"]) == pytest.approx(0.9 * float(info["loss/bc"]) - 0.1, abs=1e-5)


def test_init_checkpoint_starts_from_its_networks(tmp_path) -> None:
    pytest.importorskip("pybullet")
    import tdrl

    tiny = dict(expert_episodes=2, batch_size=8, eval_episodes=0, log_every=20,
                checkpoint_every=0, point_widths=(8, 16), actor_hidden=(16,), critic_hidden=(16,),
                env_kwargs={"num_points": 32, "include_gripper_points": True, "camera_size": 48,
                            "horizon": 10}, total_steps=1, updates_per_step=0.0, progress=False,
                verbose=False)
    tdrl.train("ga_ddpg", run_dir=tmp_path / "bc", pretrain_updates=5, online=False,
               use_rl=False, **tiny)
    ckpt = sorted((tmp_path / "bc" / "checkpoints").glob("*.pt"))[-1]
    # eval_every (a preset's) with eval_episodes 0 evaluates nothing rather than failing
    tdrl.train("ga_ddpg", run_dir=tmp_path / "ft", pretrain_updates=0,
               online=False, init_checkpoint=str(ckpt), dagger_label="approach",
               dataset=str(tmp_path / "bc" / "expert_dataset.pt"),
               **{**tiny, "total_steps": 30, "eval_every": 10})
    after = sorted((tmp_path / "ft" / "checkpoints").glob("*.pt"))[-1]
    a = torch.load(ckpt, weights_only=True)["state"]["agent"]
    c = torch.load(after, weights_only=True)["state"]["agent"]
    for net in ("actor", "critic", "actor_targ", "critic_targ"):
        for k, v in a[net].items():
            assert torch.equal(v, c[net][k]), (net, k)
    assert c["n_updates"] == 0  # counters and optimisers start fresh
    with pytest.raises(tdrl.errors.UserError, match="widths"):
        tdrl.train("ga_ddpg", run_dir=tmp_path / "bad", pretrain_updates=0,
                   online=False, init_checkpoint=str(ckpt),
                   dataset=str(tmp_path / "bc" / "expert_dataset.pt"),
                   **{**tiny, "point_widths": (8, 8)})


def test_act_with_target_deploys_the_polyak_averaged_actor() -> None:
    agent = _agent()
    with torch.no_grad():  # a target that differs from the online actor
        for p in agent.actor_targ.parameters():
            p.add_(0.1)
    obs = {"points": 0.1 * np.ones((10, 3), np.float32), "time_left": np.ones(1, np.float32),
           "gripper_points": geo.gripper_control_points().astype(np.float32)}
    online, target = agent.policy()(obs), agent.policy(actor=agent.actor_targ)(obs)
    assert not np.allclose(online, target)
    for flag, want in ((False, online), (True, target)):
        cfg = dict(point_widths=[8, 16], actor_hidden=[16], act_with_target=flag)
        payload = {"config": cfg, "state": {"agent": agent.state_dict()}}
        np.testing.assert_allclose(gd.load_policy(payload)(obs), want, atol=1e-6)
    # runs saved before the switch existed deploy μ_θ
    payload = {"config": dict(point_widths=[8, 16], actor_hidden=[16]),
               "state": {"agent": agent.state_dict()}}
    np.testing.assert_allclose(gd.load_policy(payload)(obs), online, atol=1e-6)


def test_model_selection_keeps_the_best_validation_actor_and_deploys_it() -> None:
    agent = _agent(act_with_target=True)
    obs = {"points": 0.1 * np.ones((10, 3), np.float32), "time_left": np.ones(1, np.float32),
           "gripper_points": geo.gripper_control_points().astype(np.float32)}
    assert agent.deployed() is agent.actor_targ  # nothing selected yet: the candidate

    def shift(by: float) -> None:
        with torch.no_grad():
            for p in agent.actor_targ.parameters():
                p.add_(by)
    assert agent.keep_if_best(0.80, 3000)
    first = agent.policy(actor=agent.deployed())(obs)
    shift(0.1)
    assert not agent.keep_if_best(0.70, 6000)  # worse: the copy stays what it was
    np.testing.assert_allclose(agent.policy(actor=agent.deployed())(obs), first, atol=1e-6)
    assert not np.allclose(agent.policy(actor=agent.actor_targ)(obs), first)
    assert agent.keep_if_best(0.80, 9000)  # a tie goes to the later actor
    assert (agent.deploy_score, agent.deploy_step) == (0.80, 9000)
    kept = agent.policy(actor=agent.actor_targ)(obs)
    shift(0.1)  # later updates do not move the kept copy
    np.testing.assert_allclose(agent.policy(actor=agent.deployed())(obs), kept, atol=1e-6)
    # checkpoints carry it, and a loaded run deploys it
    state = agent.state_dict()
    other = _agent(act_with_target=True)
    other.load_state_dict(state)
    np.testing.assert_allclose(other.policy(actor=other.deployed())(obs), kept, atol=1e-6)
    assert (other.deploy_score, other.deploy_step) == (0.80, 9000)
    payload = {"config": dict(point_widths=[8, 16], actor_hidden=[16], act_with_target=True),
               "state": {"agent": state}}
    np.testing.assert_allclose(gd.load_policy(payload)(obs), kept, atol=1e-6)


def test_model_selection_must_not_use_the_held_out_split() -> None:
    with pytest.raises(gd.ConfigError, match="select_split"):
        gd.Config(select_episodes=10, select_split="test", eval_split="test")
    with pytest.raises(gd.ConfigError, match="select_every"):
        gd.Config(select_episodes=10, select_every=0)
    with pytest.raises(gd.ConfigError, match="not an object split"):
        gd.Config(select_episodes=10, select_split="val")
