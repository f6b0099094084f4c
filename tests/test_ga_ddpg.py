"""GA-DDPG: pose loss values, gradient isolation of the heads, hindsight goals, mixed sampling,
save/load, and a tiny end-to-end run on the real PyBullet env."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tdrl.algos import ga_ddpg as gd
from tdrl.algos import ga_ddpg_train
from tdrl.algos.td3 import td3_target
from tdrl.envs.grasp import geometry as geo
from tdrl.replay.grasp import Episode, GraspBatch, GraspReplay, MixedSampler, PointObs, hindsight_goals

CPS = torch.as_tensor(geo.gripper_control_points(), dtype=torch.float32)


def _rotz(angle: float) -> np.ndarray:
    return geo.rotvec_to_matrix(np.array([0.0, 0.0, angle]))


def test_pose_loss_zero_for_identical_poses() -> None:
    rot = torch.as_tensor(np.stack([_rotz(0.3), geo.rotvec_to_matrix([0.1, -0.2, 0.5])]),
                          dtype=torch.float32)
    t = torch.tensor([[0.1, 0.0, 0.2], [-0.3, 0.05, 0.0]])
    loss = gd.pose_loss(rot, t, rot, t, CPS, torch.ones(2))
    assert loss.item() == pytest.approx(0.0, abs=1e-7)


def test_pose_loss_hand_computed_translation_and_rotation() -> None:
    eye = torch.eye(3)[None]
    # translation by (0.01, -0.02, 0.03): every point moves by |.|₁ = 0.06
    loss = gd.pose_loss(eye, torch.tensor([[0.01, -0.02, 0.03]]), eye, torch.zeros(1, 3), CPS,
                        torch.ones(1))
    assert loss.item() == pytest.approx(0.06, rel=1e-5)
    # rotation by π about z: (x, y, z) → (−x, −y, z); all control points have x = 0, so each
    # point's L1 error is 2|y|: fingers and tips (|y| = 0.04) give 0.08, wrist and palm 0
    rot = torch.as_tensor(_rotz(math.pi), dtype=torch.float32)[None]
    loss = gd.pose_loss(rot, torch.zeros(1, 3), eye, torch.zeros(1, 3), CPS, torch.ones(1))
    assert loss.item() == pytest.approx(4 * 0.08 / 6, rel=1e-5)
    # agrees with the env's numpy helper on a random pair
    a = geo.delta_matrix(np.array([0.02, 0.0, -0.01]), np.array([0.2, 0.1, -0.3]))
    ta = torch.as_tensor(a, dtype=torch.float32)[None]
    loss = gd.pose_loss(ta[:, :3, :3], ta[:, :3, 3], eye, torch.zeros(1, 3), CPS, torch.ones(1))
    assert loss.item() == pytest.approx(geo.control_point_distance(a, np.eye(4)), rel=1e-5)


def test_pose_loss_mask_ignores_unlabelled_rows() -> None:
    eye = torch.eye(3).repeat(2, 1, 1)
    t = torch.tensor([[0.01, 0.0, 0.0], [5.0, 5.0, 5.0]])
    loss = gd.pose_loss(eye, t, eye, torch.zeros(2, 3), CPS, torch.tensor([1.0, 0.0]))
    assert loss.item() == pytest.approx(0.01, rel=1e-5)


def _cfg(**kw) -> gd.Config:
    base = dict(point_widths=(8, 16), actor_hidden=(16,), critic_hidden=(16,), batch_size=4,
                expert_episodes=1, policy_delay=1)
    return gd.Config(**{**base, **kw})


def _batch(b: int = 4, n: int = 10) -> GraspBatch:
    g = torch.Generator().manual_seed(0)

    def obs() -> PointObs:
        return PointObs(0.1 * torch.randn(b, n, 3, generator=g), torch.rand(b, 1, generator=g),
                        CPS.expand(b, 6, 3))
    goal = torch.eye(4).repeat(b, 1, 1)
    goal[:, :3, 3] = 0.1 * torch.randn(b, 3, generator=g)
    return GraspBatch(obs(), torch.rand(b, 6, generator=g) * 2 - 1, torch.ones(b), obs(),
                      torch.zeros(b), torch.rand(b, 6, generator=g) * 2 - 1, torch.ones(b), goal,
                      torch.ones(b))


def _grads(module: torch.nn.Module) -> dict[str, bool]:
    return {n: p.grad is not None and bool(p.grad.abs().sum() > 0)
            for n, p in module.named_parameters()}


def test_actor_aux_gradients_reach_only_encoder_and_goal_head() -> None:
    agent = gd.GADDPG(_cfg(), 0.03, math.radians(15))
    b = _batch()
    _, goal = agent.actor.act_and_goal(b.obs)
    gd.aux_loss(goal, b, agent.control_points).backward()
    got = _grads(agent.actor)
    assert all(v for n, v in got.items() if n.startswith(("encoder", "goal_head")))
    assert not any(v for n, v in got.items() if n.startswith("action_head"))
    assert all(p.grad is None for p in agent.critic.parameters())


def test_critic_aux_gradients_reach_only_encoder_and_goal_head() -> None:
    agent = gd.GADDPG(_cfg(), 0.03, math.radians(15))
    b = _batch()
    _, goal = agent.critic.q_and_goal(b.obs, b.act)
    gd.aux_loss(goal, b, agent.control_points).backward()
    got = _grads(agent.critic)
    assert all(v for n, v in got.items() if n.startswith(("encoder", "goal_head")))
    assert not any(v for n, v in got.items() if n.startswith("q_heads"))
    assert all(p.grad is None for p in agent.actor.parameters())


def test_actor_step_leaves_critic_and_critic_step_leaves_actor() -> None:
    agent = gd.GADDPG(_cfg(), 0.03, math.radians(15))
    b = _batch()
    critic_before = [p.clone() for p in agent.critic.parameters()]
    agent.actor_step(b, lam=0.2)
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in agent.critic.parameters())
    assert all(torch.equal(a, c) for a, c in zip(critic_before, agent.critic.parameters(),
                                                 strict=True))
    actor_before = [p.clone() for p in agent.actor.parameters()]
    agent.critic_step(b)
    assert all(torch.equal(a, c) for a, c in zip(actor_before, agent.actor.parameters(),
                                                 strict=True))
    # targets (encoders included) are separate copies that gradients never touch
    assert all(not p.requires_grad for p in agent.critic_targ.parameters())
    assert agent.critic_targ.encoder is not agent.critic.encoder


def test_update_without_critic_is_one_bc_step_and_leaves_the_critic() -> None:
    # the BC part of pretraining (pretrain_critic_updates): an actor step on every update, even at
    # policy_delay 2, and the critic and its target untouched
    agent = gd.GADDPG(_cfg(policy_delay=2), 0.03, math.radians(15))
    b = _batch()
    critic_before = [p.clone() for p in [*agent.critic.parameters(), *agent.critic_targ.parameters()]]
    for _ in range(3):
        actor_before = [p.clone() for p in agent.actor.parameters()]
        info = agent.update(b, lam=0.0, critic=False)
        assert "loss/bc" in info and "loss/q" not in info
        assert not all(torch.equal(a, c) for a, c in zip(actor_before, agent.actor.parameters(),
                                                         strict=True))
    assert all(torch.equal(a, c) for a, c in zip(
        critic_before, [*agent.critic.parameters(), *agent.critic_targ.parameters()], strict=True))
    assert "loss/q" in agent.update(b, lam=0.0)  # with the critic again: TD3's critic step


def test_early_fusion_critic_depends_on_action_per_point_and_late_fusion_too() -> None:
    b = _batch()
    for fusion in ("early", "late"):
        critic = gd.GraspCritic((8, 16), (16,), fusion)
        q1, q2 = critic(b.obs, b.act), critic(b.obs, -b.act)
        assert q1.shape == (2, 4) and not torch.allclose(q1, q2)


def test_gripper_points_reach_the_network() -> None:
    actor = gd.GraspActor((8, 16), (16,))
    b = _batch()
    moved = PointObs(b.obs.points, b.obs.time_left, b.obs.gripper_points + 0.05)
    assert not torch.allclose(actor(b.obs), actor(moved))


def test_td_target_and_critic_objective_values() -> None:
    y = td3_target(torch.tensor([1.0, 0.0]), torch.tensor([1.0, 0.0]),
                   torch.tensor([[0.5, 0.8], [0.7, 0.6]]), gamma=0.95)
    assert y.tolist() == pytest.approx([1.0, 0.95 * 0.6])
    # smooth-L1 with β = 1: 0.5 x² below 1, |x| − 0.5 above; Σ over the two critics
    q = torch.tensor([[0.6, 0.0], [3.0, 0.0]])
    loss = gd.critic_objective(q, torch.zeros(2), torch.tensor(0.1))
    assert loss.item() == pytest.approx((0.5 * 0.36) / 2 + (3.0 - 0.5) / 2 + 0.1)
    assert gd.actor_objective(torch.tensor(2.0), torch.tensor([1.0, 3.0]), torch.tensor(0.5),
                              0.2).item() == pytest.approx(0.8 * 2 - 0.2 * 2 + 0.5)
    assert gd.actor_objective(torch.tensor(2.0), torch.tensor([1.0, 3.0]), torch.tensor(0.5),
                              0.2, 0.25).item() == pytest.approx(0.8 * 2 - 0.2 * 2 + 0.25 * 0.5)


def test_actor_aux_weight_scales_only_the_goal_heads_gradient() -> None:
    def grads(weight: float) -> dict[str, torch.Tensor]:
        torch.manual_seed(0)
        agent = gd.GADDPG(_cfg(actor_aux_weight=weight), 0.03, math.radians(15))
        agent.actor_opt.step = lambda: None  # keep the gradients of one step, not the update
        agent.actor_step(_batch(), lam=0.2)
        return {n: p.grad.clone() for n, p in agent.actor.named_parameters()}

    full, quarter, none = grads(1.0), grads(0.25), grads(0.0)
    # both heads are present, so the loop below checks something
    assert {n.split(".")[0] for n in full} >= {"goal_head", "action_head", "encoder"}
    for name, g in full.items():
        if name.startswith("goal_head"):
            # the head sees L_AUX only, so its gradient is w times the w = 1 one
            assert torch.allclose(quarter[name], 0.25 * g, atol=1e-7), name
            assert none[name].abs().max() == 0, name
        elif name.startswith("action_head"):
            # L_BC and −λQ do not depend on w
            assert torch.allclose(quarter[name], g, atol=1e-7), name
    # the encoder is shared, so it gets a different gradient
    encoder = [n for n in full if n.startswith("encoder.")]
    assert encoder and not all(torch.allclose(quarter[n], full[n]) for n in encoder)


def test_hindsight_goal_is_final_pose_relative_to_each_step() -> None:
    rng = np.random.default_rng(0)
    poses = np.stack([geo.delta_matrix(rng.normal(size=3), rng.normal(size=3)) for _ in range(5)])
    final = geo.delta_matrix(np.array([0.5, 0.1, 0.2]), np.array([0.3, 0.0, 1.0]))
    goals = hindsight_goals(poses, final)
    for t in range(5):
        np.testing.assert_allclose(goals[t], geo.invert(poses[t]) @ final, atol=1e-10)
        np.testing.assert_allclose(poses[t] @ goals[t], final, atol=1e-10)  # reaches T_T
    np.testing.assert_allclose(hindsight_goals(final[None], final)[0], np.eye(4), atol=1e-12)


def _episode(n: int, value: float, points: int = 4) -> Episode:
    obs = [{"points": np.full((points, 3), value, np.float32),
            "time_left": np.array([1 - t / n], np.float32)} for t in range(n)]
    return Episode(obs=obs, act=[np.full(6, value, np.float32)] * n, rew=[0.0] * (n - 1) + [1.0],
                   expert_act=[None] * n, goal=[np.eye(4)] * n, ee_pose=[np.eye(4)] * n,
                   final_obs={"points": np.zeros((points, 3), np.float32),
                              "time_left": np.zeros(1, np.float32)})


def test_replay_stores_episodes_with_next_obs_and_terminal_flag() -> None:
    buf = GraspReplay(5, 4, gripper_points=True)
    buf.add_episode(_episode(3, 0.5))
    b = buf.batch(torch.arange(3))
    assert b.terminated.tolist() == [0.0, 0.0, 1.0] and b.rew.tolist() == [0.0, 0.0, 1.0]
    assert b.next_obs.time_left[:, 0].tolist() == pytest.approx([2 / 3, 1 / 3, 0.0])
    assert b.has_expert.sum() == 0 and b.has_goal.sum() == 3
    assert b.obs.gripper_points.shape == (3, 6, 3)
    buf.add_episode(_episode(3, 0.25))  # wraps around: 6 steps into 5 slots
    assert len(buf) == 5 and buf.pos == 1
    assert buf.points[0, 0, 0].item() == pytest.approx(0.25)
    clone = GraspReplay(5, 4, gripper_points=True)
    clone.load_state_dict(buf.state_dict())
    assert torch.equal(clone.sample_indices(8), buf.sample_indices(8))


def test_mixed_sampler_honours_the_ratio() -> None:
    expert, online = GraspReplay(100, 4, False, seed=1), GraspReplay(100, 4, False, seed=2)
    expert.add_episode(_episode(20, 1.0))
    sampler = MixedSampler(expert, online, online_fraction=0.25)
    assert sampler.split(64) == (64, 0)  # nothing online yet: all expert
    online.add_episode(_episode(20, -1.0))
    for _ in range(5):
        b = sampler.sample(64)
        assert (b.act[:, 0] == -1.0).sum() == 16 and (b.act[:, 0] == 1.0).sum() == 48
    assert MixedSampler(expert, online, 0.5).split(7) == (3, 4)


def test_bc_update_learns_a_point_dependent_action() -> None:
    # the expert action is the cloud's per-axis maximum (a max-pool can represent it): BC must
    # fit it on a fixed batch
    torch.manual_seed(0)
    agent = gd.GADDPG(_cfg(use_rl=False, actor_aux=False, critic_aux=False, actor_lr=3e-3,
                           point_widths=(32, 32), actor_hidden=(32,)), 0.03, math.radians(15))
    b = _batch(b=32)
    target = (b.obs.points.max(dim=1).values * 4).clamp(-1, 1)
    b = b._replace(expert_act=torch.cat([target, torch.zeros(32, 3)], dim=1))
    first = agent.update(b)["loss/bc"].item()
    for _ in range(200):
        last = agent.update(b)["loss/bc"].item()
    assert last < 0.2 * first


def test_config_rejects_bad_values() -> None:
    from tdrl.errors import ConfigError

    with pytest.raises(ConfigError, match="train_split"):
        gd.Config(env_kwargs={"split": "test"})
    with pytest.raises(ConfigError, match="lam"):
        gd.Config(lam=1.5)
    with pytest.raises(ConfigError, match="actor-aux-weight"):
        gd.Config(actor_aux_weight=-0.5)
    with pytest.raises(ConfigError, match="num-envs"):
        gd.Config(num_envs=2)
    with pytest.raises(ConfigError, match="pretrain_critic_updates"):
        gd.Config(pretrain_critic_updates=-1)
    with pytest.raises(ConfigError, match="expert-tilts-deg"):
        gd.Config(expert_tilts_deg=(0.0, 75.0))
    with pytest.raises(ConfigError, match="expert-tilts-deg"):
        gd.Config(expert_tilts_deg=())


# short episodes and a small camera keep the PyBullet part of these runs to a few seconds
TINY = dict(total_steps=40, expert_episodes=2, pretrain_updates=10, batch_size=8, eval_episodes=0,
            log_every=20, checkpoint_every=0, point_widths=(8, 16), actor_hidden=(16,),
            critic_hidden=(16,), env_kwargs={"num_points": 32, "include_gripper_points": True,
                                              "camera_size": 48, "horizon": 10})


def test_one_short_training_run_end_to_end(tmp_path) -> None:
    pytest.importorskip("pybullet")
    import tdrl

    r = tdrl.train("ga_ddpg", run_dir=tmp_path / "run", progress=False, verbose=False, **TINY)
    assert r.summary["steps"] >= 40 and r.summary["updates"] > 10
    assert (tmp_path / "run" / "expert_dataset.pt").is_file()
    payload = torch.load(sorted((tmp_path / "run" / "checkpoints").glob("*.pt"))[-1],
                         weights_only=True)
    assert payload["state"]["d_online"]["size"] >= 40
    assert payload["state"]["counters"]["online_episodes"] >= 4  # horizon 10
    assert payload["state"]["d_expert"]["size"] > 0
    # save/load: the stored policy gives the deployed actor's action (the preset deploys the
    # Polyak-averaged μ_θtarg)
    policy = gd.load_policy(payload)
    obs = {"points": np.zeros((32, 3), np.float32), "time_left": np.ones(1, np.float32),
           "gripper_points": geo.gripper_control_points().astype(np.float32)}
    actor = gd.GraspActor((8, 16), (16,))
    deployed = "actor_targ" if payload["config"]["act_with_target"] else "actor"
    actor.load_state_dict(payload["state"]["agent"][deployed])
    from tdrl.replay.grasp import obs_to_tensors

    np.testing.assert_allclose(policy(obs), actor(obs_to_tensors(obs))[0].detach().numpy())
    # a slim export evaluates through the public API on the held-out split
    gd.export_policy(tmp_path / "run", tmp_path / "slim")
    result = tdrl.evaluate(tmp_path / "slim", episodes=1, env_kwargs={"split": "test"})
    assert "success_rate" in result


def test_expert_tilts_reach_the_expert_and_its_goal_set(tmp_path, monkeypatch) -> None:
    pytest.importorskip("pybullet")
    import tdrl

    experts: list[ga_ddpg_train.GraspExpert] = []
    real = ga_ddpg_train.GraspExpert

    def spy(env: object, config: gd.ExpertConfig | None = None) -> ga_ddpg_train.GraspExpert:
        experts.append(real(env, config))
        return experts[-1]

    monkeypatch.setattr(ga_ddpg_train, "GraspExpert", spy)
    tdrl.train("ga_ddpg", run_dir=tmp_path / "run", progress=False, verbose=False,
               **{**TINY, "total_steps": 10, "expert_tilts_deg": (0.0,)})
    assert experts[0].config.tilts_deg == (0.0,)
    # its goal set is synthesised from the straight-down approach alone
    np.testing.assert_allclose(experts[0]._approaches, [[0.0, 0.0, -1.0]], atol=1e-12)


def test_train_env_kwargs_reach_the_training_env_only(tmp_path, monkeypatch) -> None:
    pytest.importorskip("pybullet")
    import tdrl

    made: list[dict[str, object]] = []
    real = ga_ddpg_train.make_env

    def spy(env_id: str, **kwargs: object) -> object:
        made.append(kwargs)
        return real(env_id, **kwargs)

    monkeypatch.setattr(ga_ddpg_train, "make_env", spy)
    r = tdrl.train("ga_ddpg", run_dir=tmp_path / "run", progress=False, verbose=False,
                   **{**TINY, "total_steps": 10, "eval_episodes": 1,
                      "train_env_kwargs": {"motion": "handover", "motion_prob": 0.5}})
    train_env, eval_env = made[0], made[-1]
    assert train_env["split"] == "train" and train_env["motion"] == "handover"
    assert train_env["motion_prob"] == 0.5 and train_env["num_points"] == 32
    assert eval_env["split"] == "test" and "motion" not in eval_env  # nor in `tdrl eval RUN`
    assert "eval/success_rate" in r.summary
    with pytest.raises(gd.ConfigError, match="split"):
        gd.Config(train_env_kwargs={"split": "test"})


@pytest.mark.parametrize("self_bc", [False, True])
def test_expert_false_never_calls_the_expert(tmp_path, monkeypatch, self_bc: bool) -> None:
    pytest.importorskip("pybullet")
    import tdrl
    from tdrl.envs.grasp import expert as expert_module

    tdrl.train("ga_ddpg", run_dir=tmp_path / "init", progress=False, verbose=False,
               **{**TINY, "total_steps": 1, "online": False})
    init = sorted((tmp_path / "init" / "checkpoints").glob("*.pt"))[-1]

    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("the expert was asked")

    monkeypatch.setattr(ga_ddpg_train, "GraspExpert", forbidden)
    for name in ("goal_pose", "action", "chosen_grasp", "grasp_set", "target_pose"):
        monkeypatch.setattr(expert_module.GraspExpert, name, forbidden)
    real = ga_ddpg_train.rollout

    def succeeding(*args: object, **kwargs: object) -> object:
        ep = real(*args, **kwargs)
        ep.success = True  # as if every grasp had lifted: self_bc labels all of it
        return ep

    monkeypatch.setattr(ga_ddpg_train, "rollout", succeeding)
    tdrl.train("ga_ddpg", run_dir=tmp_path / "ft", progress=False, verbose=False,
               **{**TINY, "total_steps": 20, "expert": False, "init_checkpoint": str(init),
                  "self_bc": self_bc})
    state = torch.load(sorted((tmp_path / "ft" / "checkpoints").glob("*.pt"))[-1],
                       weights_only=True)["state"]
    assert state["d_expert"]["size"] == 0 and state["counters"]["expert_episodes"] == 0
    n = state["d_online"]["size"]
    online = {k: state["d_online"][k][:n] for k in ("has_expert", "expert_act", "act")}
    assert n >= 20 and bool((online["has_expert"] == float(self_bc)).all())
    if self_bc:  # the label is the executed action itself
        torch.testing.assert_close(online["expert_act"], online["act"])
    assert not (tmp_path / "ft" / "expert_dataset.pt").exists()


def test_expert_false_needs_a_policy_to_start_from() -> None:
    with pytest.raises(gd.ConfigError, match="init-checkpoint"):
        gd.Config(expert=False)
    with pytest.raises(gd.ConfigError, match="dataset"):
        gd.Config(expert=False, init_checkpoint="a.pt", dataset="d.npz")


def test_resume_reuses_buffers_and_dataset(tmp_path) -> None:
    pytest.importorskip("pybullet")
    import tdrl

    first = tdrl.train("ga_ddpg", run_dir=tmp_path / "a", progress=False, verbose=False,
                       **{**TINY, "total_steps": 20})
    resumed = tdrl.train(resume=tmp_path / "a", total_steps=45, progress=False, verbose=False)
    assert resumed.summary["steps"] >= 45 > first.summary["steps"]
    # resume is exact: same data, same updates, same weights as one uninterrupted run
    whole = tdrl.train("ga_ddpg", run_dir=tmp_path / "c", progress=False, verbose=False,
                       **{**TINY, "total_steps": 45})
    assert whole.summary["steps"] == resumed.summary["steps"]

    def actor(run: str) -> dict:
        last = sorted((tmp_path / run / "checkpoints").glob("*.pt"))[-1]
        return torch.load(last, weights_only=True)["state"]["agent"]["actor"]
    for (k, a), b in zip(actor("a").items(), actor("c").values(), strict=True):
        assert torch.equal(a, b), k
    # an offline ablation on the saved dataset collects nothing and does the same update budget
    off = tdrl.train("ga_ddpg", run_dir=tmp_path / "b", progress=False, verbose=False,
                     **{**TINY, "online": False, "use_rl": False, "actor_aux": False,
                        "critic_aux": False, "dataset": str(tmp_path / "a" / "expert_dataset.pt")})
    assert off.summary["updates"] == 10 + 40


def test_resume_without_buffers_reloads_the_runs_dataset(tmp_path) -> None:
    pytest.importorskip("pybullet")
    import tdrl

    tdrl.train("ga_ddpg", run_dir=tmp_path / "a", progress=False, verbose=False,
               **{**TINY, "total_steps": 20, "checkpoint_buffers": False})
    size = torch.load(tmp_path / "a" / "expert_dataset.pt", weights_only=True)["size"]
    assert size > 0
    tdrl.train(resume=tmp_path / "a", total_steps=30, progress=False, verbose=False)
    last = sorted((tmp_path / "a" / "checkpoints").glob("*.pt"))[-1]
    assert torch.load(last, weights_only=True)["step"] >= 30
    # the dataset file was neither emptied nor re-collected
    assert torch.load(tmp_path / "a" / "expert_dataset.pt", weights_only=True)["size"] == size


def test_pretraining_trains_the_critic_only_in_its_last_updates(tmp_path) -> None:
    pytest.importorskip("pybullet")
    import tdrl

    def pretrained(name: str, **kw) -> dict:
        tdrl.train("ga_ddpg", run_dir=tmp_path / name, progress=False, verbose=False,
                   **{**TINY, "expert_episodes": 1, "total_steps": 1, "online": False, **kw})
        first = sorted((tmp_path / name / "checkpoints").glob("*.pt"))[0]  # after pretraining
        return torch.load(first, weights_only=True)["state"]["agent"]
    bc_only = pretrained("bc", pretrain_critic_updates=0)
    warm = pretrained("warm", pretrain_critic_updates=4)
    # a critic never updated still equals its target copy; the actor moved in both runs
    assert all(torch.equal(a, b) for a, b in zip(bc_only["critic"].values(),
                                                 bc_only["critic_targ"].values(), strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(warm["critic"].values(),
                                                     warm["critic_targ"].values(), strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(bc_only["actor"].values(),
                                                     bc_only["actor_targ"].values(), strict=True))


def test_online_fresh_optimizer_resets_adam_after_pretraining_only(tmp_path) -> None:
    pytest.importorskip("pybullet")
    import tdrl

    def checkpoints(name: str, **kw) -> tuple[dict, dict]:
        """The agent state after pre-training (step 0) and at the end of one later update."""
        tdrl.train("ga_ddpg", run_dir=tmp_path / name, progress=False, verbose=False,
                   **{**TINY, "expert_episodes": 1, "total_steps": 1, "online": False,
                      "checkpoint_every": 0, "policy_delay": 1, **kw})
        files = sorted((tmp_path / name / "checkpoints").glob("*.pt"))
        first, last = (torch.load(f, weights_only=True)["state"]["agent"] for f in (files[0], files[-1]))
        return first, last
    # explicit both ways: tdrl.train applies the preset, which resets
    kept, kept_end = checkpoints("kept", online_fresh_optimizer=False)
    fresh, fresh_end = checkpoints("fresh", online_fresh_optimizer=True)
    # the same pre-trained weights; only the optimiser states differ
    for k in ("actor", "critic"):
        assert all(torch.equal(a, b) for a, b in zip(kept[k].values(), fresh[k].values(),
                                                     strict=True))
    for k in ("actor_opt", "critic_opt"):
        assert kept[k]["state"] and not fresh[k]["state"]
        assert fresh[k]["param_groups"][0]["lr"] == kept[k]["param_groups"][0]["lr"]
        # only once: the one update after pre-training is the fresh optimiser's first step,
        # while the carried-over one counts on from pre-training's 10
        steps = {int(v["step"]) for v in fresh_end[k]["state"].values()}
        assert steps == {1}, steps
        assert {int(v["step"]) for v in kept_end[k]["state"].values()} == {11}


def test_model_selection_rounds_leave_training_alone_and_pick_the_deployed_actor(
        tmp_path) -> None:
    pytest.importorskip("pybullet")
    import tdrl

    plain = tdrl.train("ga_ddpg", run_dir=tmp_path / "a", progress=False, verbose=False,
                       **{**TINY, "total_steps": 30})
    picked = tdrl.train("ga_ddpg", run_dir=tmp_path / "b", progress=False, verbose=False,
                        **{**TINY, "total_steps": 30, "select_episodes": 1, "select_every": 10,
                           "select_from": 10})
    assert plain.summary["steps"] == picked.summary["steps"]
    assert 10 <= picked.summary["deployed_step"] <= picked.summary["steps"]

    def agent(run: str) -> dict:
        last = sorted((tmp_path / run / "checkpoints").glob("*.pt"))[-1]
        return torch.load(last, weights_only=True)["state"]["agent"]
    a, b = agent("a"), agent("b")
    # validation episodes use their own env and seeds: the training is the same update for update
    for k in a["actor"]:
        assert torch.equal(a["actor"][k], b["actor"][k]), k
    assert "actor_deploy" not in a and "actor_deploy" in b
    assert "select/success_rate" in (tmp_path / "b" / "metrics.csv").read_text()  # logged


def test_the_registry_finds_the_phases_in_tdrl_algos_ga_ddpg_whichever_module_comes_first() -> None:
    import subprocess
    import sys

    from tdrl.registry import get_algo

    spec = get_algo("ga_ddpg")
    assert spec.train_fn() is ga_ddpg_train.train and spec.config_cls() is gd.Config
    assert gd.load_expert_dataset is ga_ddpg_train.load_expert_dataset
    with pytest.raises(AttributeError, match="no attribute 'critic_pick'"):
        _ = gd.critic_pick
    # a fresh interpreter that imports the training module first (a cycle would fail here)
    code = ("import tdrl.algos.ga_ddpg_train as t, tdrl.algos.ga_ddpg as g; "
            "assert g.train is t.train and g.make_eval_env is t.make_eval_env; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.stdout.strip() == "ok", out.stderr


def test_handover_preset_loads_strictly_and_starts_from_the_shipped_policy() -> None:
    from pathlib import Path

    import tdrl

    root = Path(__file__).resolve().parents[1]
    path = root / "configs" / "ga_ddpg" / "tdrl-PandaGrasp-v0-handover.yaml"
    assert path.read_text().startswith("#")
    cfg = tdrl.api.resolve_config("ga_ddpg", "tdrl/PandaGrasp-v0", config=path)
    assert cfg.train_env_kwargs["motion"] == "handover" and "motion" not in cfg.env_kwargs
    assert cfg.env_kwargs["cloud_memory"] == 1 and cfg.pretrain_updates == 0
    assert (root / str(cfg.init_checkpoint)).is_file() and not cfg.checkpoint_buffers
