"""The grasp env's `point_age` option (the last frames' points, each with its age in steps) and
GA-DDPG's zero-initialised widening of a checkpoint's first PointNet layer for the new channel."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tdrl.algos import ga_ddpg as gd
from tdrl.envs.grasp import geometry as geo
from tdrl.pointnet import GraspActor, GraspCritic, extra_point_channels, widen_point_input
from tdrl.replay.grasp import Episode, GraspReplay, PointObs

CPS = torch.as_tensor(geo.gripper_control_points(), dtype=torch.float32)


def test_point_age_is_off_by_default_and_needs_frames_kept_apart() -> None:
    pytest.importorskip("pybullet")
    from tdrl.envs.grasp.env import GraspConfig, PandaGraspEnv

    assert GraspConfig().point_age is False
    with pytest.raises(ValueError, match="point_age"):
        GraspConfig(point_age=True)  # cloud_memory=0 merges every frame's voxels
    env = PandaGraspEnv(num_points=32, split="test", cloud_memory=2)
    try:
        obs, _ = env.reset(seed=3)
        assert obs["points"].shape == (32, 3) == env.observation_space["points"].shape
    finally:
        env.close()


def test_point_age_values_and_newest_frame_equal_cloud_memory_one() -> None:
    pytest.importorskip("pybullet")
    from tdrl.envs.grasp.env import PandaGraspEnv

    # the same handed-over episode observed two ways; the gripper waits, the hand moves
    aged = PandaGraspEnv(num_points=64, motion="handover", split="test", cloud_memory=3,
                         point_age=True)
    latest = PandaGraspEnv(num_points=64, motion="handover", split="test", cloud_memory=1)
    try:
        obs, _ = aged.reset(seed=10003)
        latest.reset(seed=10003)
        history = [latest.world_points()]  # cloud_memory=1's cloud after each step
        assert obs["points"].shape == (64, 4) and aged.observation_space.contains(obs)
        for t in range(1, 6):
            obs, *_ = aged.step(np.zeros(6, np.float32))
            latest.step(np.zeros(6, np.float32))
            history.append(latest.world_points())
            points, ages = aged.world_points(), aged.world_point_ages()
            # ages are whole steps since the frame; the object is in view at every step here
            assert set(np.unique(ages)) == set(range(min(t, 2) + 1))
            for age in range(min(t, 2) + 1):  # frame `age` steps ago = cloud_memory=1 then
                np.testing.assert_array_equal(points[ages == age], history[t - age])
            assert set(np.unique(obs["points"][:, 3])) <= {0.0, 1.0, 2.0}
            assert aged.observation_space.contains(obs)
        # the moving object's older frames lie elsewhere: the channel carries motion
        old, new = points[ages == 2].mean(axis=0), points[ages == 0].mean(axis=0)
        assert np.linalg.norm(new - old) > 1e-3
    finally:
        aged.close()
        latest.close()


def _obs(b: int, n: int, age: bool) -> PointObs:
    g = torch.Generator().manual_seed(0)
    pts, time_left = 0.1 * torch.randn(b, n, 3, generator=g), torch.rand(b, 1, generator=g)
    if age:
        pts = torch.cat([pts, torch.randint(0, 3, (b, n, 1), generator=g).float()], dim=-1)
    return PointObs(pts, time_left, CPS.expand(b, 6, 3))


def test_zero_widening_keeps_actor_and_critic_outputs() -> None:
    torch.manual_seed(0)
    old_obs, new_obs = _obs(5, 12, False), _obs(5, 12, True)
    assert torch.equal(new_obs.points[..., :3], old_obs.points)
    actor, wide = GraspActor((8, 16), (16,)), GraspActor((8, 16), (16,), extra_channels=1)
    wide.load_state_dict(widen_point_input(actor.state_dict(), 1))
    assert extra_point_channels(wide.state_dict()) == 1
    a_old, g_old = actor.act_and_goal(old_obs)
    a_new, g_new = wide.act_and_goal(new_obs)  # the ages are nonzero, their weights are not
    torch.testing.assert_close(a_new, a_old, rtol=0, atol=1e-6)
    torch.testing.assert_close(g_new, g_old, rtol=0, atol=1e-6)
    act = torch.rand(5, 6) * 2 - 1
    for fusion in ("early", "late"):
        critic = GraspCritic((8, 16), (16,), fusion)
        wide_c = GraspCritic((8, 16), (16,), fusion, extra_channels=1)
        wide_c.load_state_dict(widen_point_input(critic.state_dict(), 1))
        torch.testing.assert_close(wide_c(new_obs, act), critic(old_obs, act), rtol=0, atol=1e-6)
        # the action columns of early fusion stayed where they were: another action differs
        assert not torch.allclose(wide_c(new_obs, -act), critic(old_obs, act))


def test_agent_widens_init_state_and_learns_the_new_column() -> None:
    cfg = gd.Config(point_widths=(8, 16), actor_hidden=(16,), critic_hidden=(16,), batch_size=4,
                    expert_episodes=1, policy_delay=1, use_rl=False, actor_lr=1e-2)
    old = gd.GADDPG(cfg, 0.03, math.radians(15))
    agent = gd.GADDPG(cfg, 0.03, math.radians(15), extra_channels=1)
    assert agent.load_networks(old.state_dict()) == 1
    assert old.load_networks(old.state_dict()) == 0
    new_obs = _obs(4, 10, True)
    old_obs = PointObs(new_obs.points[..., :3], new_obs.time_left, new_obs.gripper_points)
    for name in ("actor", "actor_targ"):
        torch.testing.assert_close(getattr(agent, name)(new_obs), getattr(old, name)(old_obs),
                                   rtol=0, atol=1e-6)
    for name in ("critic", "critic_targ"):
        act = torch.zeros(4, 6)
        torch.testing.assert_close(getattr(agent, name)(new_obs, act),
                                   getattr(old, name)(old_obs, act), rtol=0, atol=1e-6)
    # a BC step gives the zero column a gradient: fine-tuning can learn to use the age
    column = agent.actor.encoder.point_mlp[0].weight[:, 4]
    assert torch.all(column == 0)
    buf = GraspReplay(50, 10, gripper_points=True, seed=0, point_dim=4)
    ep = Episode()
    for t in range(5):
        ep.obs.append({"points": new_obs.points[t % 4].numpy(), "time_left": np.ones(1, np.float32)})
        ep.act.append(np.zeros(6, np.float32))
        ep.rew.append(0.0)
        ep.expert_act.append(np.full(6, 0.5, np.float32))
        ep.goal.append(None)
    ep.final_obs = ep.obs[-1]
    buf.add_episode(ep)
    agent.update(buf.sample(4))
    assert agent.actor.encoder.point_mlp[0].weight[:, 4].abs().sum() > 0
    # the stored policy rebuilds the widened actor from its weights alone
    payload = {"config": {"point_widths": [8, 16], "actor_hidden": [16]},
               "state": {"agent": agent.state_dict()}}
    obs = {"points": new_obs.points[0].numpy(), "time_left": np.ones(1, np.float32),
           "gripper_points": CPS.numpy()}
    from tdrl.replay.grasp import obs_to_tensors

    np.testing.assert_allclose(gd.load_policy(payload)(obs),
                               agent.actor(obs_to_tensors(obs))[0].detach().numpy(), atol=1e-6)


def test_replay_stores_the_age_column_and_refuses_other_widths() -> None:
    buf = GraspReplay(20, 10, gripper_points=False, seed=0, point_dim=4)
    pts = np.zeros((10, 4), np.float32)
    pts[:, 3] = np.arange(10) % 3
    ep = Episode(obs=[{"points": pts, "time_left": np.ones(1, np.float32)}] * 2,
                 act=[np.zeros(6, np.float32)] * 2, rew=[0.0, 1.0], expert_act=[None, None],
                 goal=[None, None])
    ep.final_obs = ep.obs[-1]
    buf.add_episode(ep)
    np.testing.assert_array_equal(buf.sample(3).obs.points[..., 3].numpy(),
                                  np.tile(pts[:, 3], (3, 1)))
    with pytest.raises(ValueError, match="point_age"):
        GraspReplay(20, 10, gripper_points=False).load_state_dict(buf.state_dict())
