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
from tdrl.grasp_data import GraspBatch, PointObs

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


# ---- wrist-turn augmentation ---------------------------------------------------------------


def test_batched_rotvec_matches_geometry_also_near_pi() -> None:
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(64, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0.0, np.pi, 56), [0.0, 1e-7, 3.0, 3.1, 3.14, 3.1415,
                                                           np.pi - 1e-6, 2.8]])
    mats = np.stack([geo.rotvec_to_matrix(a * w) for a, w in zip(angles, axes, strict=True)])
    got = gd.matrix_to_rotvec(torch.as_tensor(mats)).numpy()
    for g, m in zip(got, mats, strict=True):  # the same rotation (θ = π has two rotvecs)
        np.testing.assert_allclose(geo.rotvec_to_matrix(g), m, atol=1e-6)
    np.testing.assert_allclose(got[:56], angles[:56, None] * axes[:56], atol=1e-6)


def test_batched_approach_action_matches_the_experts_label() -> None:
    rng = np.random.default_rng(1)
    goals = [_goal((0.004, -0.003, -0.05)), _goal((0.0, 0.0, -0.2)), _goal((0.0, 0.0, 0.02)),
             _goal((0.03, 0.0, -0.04), tilt_deg=30.0), _goal((0.0, 0.0, -0.03), tilt_deg=5.0)]
    for _ in range(40):  # random poses in and around the corridor
        g = np.eye(4)
        g[:3, :3] = geo.rotvec_to_matrix(rng.normal(scale=0.8, size=3))
        g[:3, 3] = rng.normal(scale=0.06, size=3)
        goals.append(g)
    want = np.stack([geo.delta_to_action(approach_target(g, CFG), MAX_T, MAX_R) for g in goals])
    got = gd.approach_action(torch.as_tensor(np.stack(goals)), CFG, MAX_T, MAX_R).numpy()
    np.testing.assert_allclose(got, want, atol=1e-6)


def _turn_batch(n: int = 32) -> GraspBatch:
    g = torch.Generator().manual_seed(3)
    cps = torch.as_tensor(geo.gripper_control_points(), dtype=torch.float32)
    obs = PointObs(0.1 * torch.randn(n, 20, 3, generator=g), torch.rand(n, 1, generator=g),
                   cps.expand(n, 6, 3))
    goal = torch.as_tensor(np.stack([_goal((0.0, 0.0, -0.12), tilt_deg=float(a))
                                     for a in np.linspace(0, 20, n)]), dtype=torch.float32)
    labelled = (torch.arange(n) % 4 != 0).float()  # every 4th row has no expert label
    return GraspBatch(obs, torch.zeros(n, 6), torch.zeros(n), obs, torch.zeros(n),
                      torch.rand(n, 6, generator=g), labelled, goal, torch.ones(n))


def test_wrist_turn_keeps_cloud_and_goal_together_and_relabels_only_turned_rows() -> None:
    torch.manual_seed(0)
    b = _turn_batch()
    cps = torch.as_tensor(geo.gripper_control_points(), dtype=torch.float32)
    out = gd.turn_about_wrist(b, math.pi, 1.0, CFG, MAX_T, MAX_R, cps)
    turned = (out.obs.points - b.obs.points).abs().amax(dim=(1, 2)) > 1e-6
    assert turned.sum() == 24 and not turned[::4].any()  # all labelled rows, none other
    assert torch.equal(out.expert_act[::4], b.expert_act[::4])
    assert torch.equal(out.obs.gripper_points, b.obs.gripper_points)  # fixed to the hand
    assert torch.equal(out.next_obs.points, b.next_obs.points) and torch.equal(out.act, b.act)
    for i in np.flatnonzero(turned.numpy()):
        # the cloud seen from the grasp is unchanged: up to the twin's π turn about its z axis
        in_grasp_before = geo.transform_points(geo.invert(b.goal[i].double().numpy()),
                                               b.obs.points[i].double().numpy())
        in_grasp_after = geo.transform_points(geo.invert(out.goal[i].double().numpy()),
                                              out.obs.points[i].double().numpy())
        flipped = in_grasp_before * [-1.0, -1.0, 1.0]
        assert min(np.abs(in_grasp_after - in_grasp_before).max(),
                   np.abs(in_grasp_after - flipped).max()) < 1e-5
        # the kept goal needs at most a quarter turn of the wrist, and its label heads for it
        yaw = math.degrees(abs(math.atan2(-out.goal[i, 0, 1], out.goal[i, 1, 1])))
        assert yaw <= 90.0 + 1e-3
        want = geo.delta_to_action(approach_target(out.goal[i].double().numpy(), CFG), MAX_T, MAX_R)
        np.testing.assert_allclose(out.expert_act[i].numpy(), want, atol=1e-5)


def test_wrist_turn_share_zero_or_angle_zero_changes_nothing_and_config_checks() -> None:
    b = _turn_batch()
    cps = torch.as_tensor(geo.gripper_control_points(), dtype=torch.float32)
    for angle, share in ((math.pi, 0.0), (0.0, 1.0)):
        out = gd.turn_about_wrist(b, angle, share, CFG, MAX_T, MAX_R, cps)
        assert torch.allclose(out.obs.points, b.obs.points) and torch.allclose(out.goal, b.goal)
    with pytest.raises(gd.ConfigError, match="wrist_turn_deg"):
        gd.Config(wrist_turn_deg=-5.0)
    with pytest.raises(gd.ConfigError, match="wrist_turn_share"):
        gd.Config(wrist_turn_share=1.5)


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


class _NearestQ(torch.nn.Module):
    """A stand-in critic: twin Q = −‖a − a_best‖² (the second head 0.1 lower), whatever s."""

    def __init__(self, a_best: torch.Tensor):
        super().__init__()
        self.a_best = a_best

    def forward(self, obs: PointObs, act: torch.Tensor) -> torch.Tensor:
        q = -((act - self.a_best) ** 2).sum(dim=1)
        return torch.stack([q, q - 0.1])


def _obs() -> dict[str, np.ndarray]:
    return {"points": 0.1 * np.ones((10, 3), np.float32), "time_left": np.ones(1, np.float32),
            "gripper_points": geo.gripper_control_points().astype(np.float32)}


def test_critic_pick_returns_the_best_rated_candidate_and_never_rates_below_mu() -> None:
    from tdrl.grasp_data import obs_to_tensors

    a_best = torch.tensor([0.5, -0.5, 0.2, 0.0, 0.1, -0.1])
    critic, o = _NearestQ(a_best), obs_to_tensors(_obs())
    mu = torch.zeros(1, 6)
    eps = 0.3 * torch.randn(15, 6, generator=torch.Generator().manual_seed(0))
    picked = gd.critic_pick(critic, o, mu, eps)
    cands = torch.cat([mu, (mu + eps).clamp(-1, 1)])
    want = cands[((cands - a_best) ** 2).sum(dim=1).argmin()]
    torch.testing.assert_close(picked, want)
    assert ((picked - a_best) ** 2).sum() < (a_best ** 2).sum()  # better than μ itself
    # candidates are clipped into the action box; with no better candidate μ stays
    far = gd.critic_pick(_NearestQ(torch.full((6,), 5.0)), o, mu, torch.full((3, 6), 4.0))
    torch.testing.assert_close(far, torch.ones(6))
    torch.testing.assert_close(gd.critic_pick(_NearestQ(torch.zeros(6)), o, mu, eps), mu[0])


def test_probe_policy_probes_at_its_rate_with_its_own_generator_only() -> None:
    agent = _agent(probe_prob=0.5)
    a_best = torch.tensor([0.9, 0.9, -0.9, 0.9, -0.9, 0.9])
    agent.critic = _NearestQ(a_best)
    obs, mu = _obs(), agent.policy()(_obs())
    # probe_prob 0: the learner's own action, and nothing drawn from the generator
    gen = torch.Generator().manual_seed(1)
    before = gen.get_state()
    policy, taken = agent.probe_policy(0.0, 16, 0.1, gen)
    np.testing.assert_array_equal(policy(obs), mu)
    assert taken == [0] and torch.equal(gen.get_state(), before)
    # probe_prob 1: every step the critic's pick; the global torch stream is untouched
    global_before = torch.get_rng_state()
    policy, taken = agent.probe_policy(1.0, 16, 0.3, torch.Generator().manual_seed(1))
    acts = [policy(obs) for _ in range(5)]
    assert taken == [5] and torch.equal(torch.get_rng_state(), global_before)
    for a in acts:  # each pick rated at least as high as μ(s), and not μ(s) here
        assert ((a - a_best.numpy()) ** 2).sum() < ((mu - a_best.numpy()) ** 2).sum()
    # probe_prob 0.5: about half of the steps, reproducibly from the generator's seed
    counts = []
    for _ in range(2):
        policy, taken = agent.probe_policy(0.5, 4, 0.1, torch.Generator().manual_seed(7))
        for _ in range(200):
            policy(obs)
        counts.append(taken[0])
    assert counts[0] == counts[1] and 70 < counts[0] < 130


class _NoCritic(torch.nn.Module):
    def forward(self, *args: object) -> torch.Tensor:
        raise AssertionError("random probes must not ask the critic")


def test_random_probes_draw_uniformly_from_the_same_candidates_without_the_critic() -> None:
    agent = _agent(use_rl=False, probe_prob=1.0, probe_pick="random")
    agent.critic = _NoCritic()
    obs, mu = _obs(), agent.policy()(_obs())
    policy, taken = agent.probe_policy(1.0, 4, 0.3, torch.Generator().manual_seed(3),
                                       pick="random")
    acts = [policy(obs) for _ in range(400)]
    assert taken == [400]
    # replay the generator: each step draws (decision, K − 1 perturbations, index), in that order
    gen, picks = torch.Generator().manual_seed(3), []
    for a in acts:
        torch.rand((), generator=gen)
        eps = 0.3 * torch.randn(3, 6, generator=gen)
        k = int(torch.randint(4, (), generator=gen))
        want = mu if k == 0 else np.clip(mu + eps[k - 1].numpy(), -1.0, 1.0)
        np.testing.assert_allclose(a, want, rtol=0, atol=1e-7)
        picks.append(k)
    assert all(70 < picks.count(k) < 130 for k in range(4))  # uniform over μ and the 3 others


def test_probe_config_checks() -> None:
    with pytest.raises(gd.ConfigError, match="probe_prob"):
        gd.Config(probe_prob=1.5)
    with pytest.raises(gd.ConfigError, match="probe_candidates"):
        gd.Config(probe_prob=0.1, probe_candidates=1)
    with pytest.raises(gd.ConfigError, match="probe-pick random"):
        gd.Config(probe_prob=0.1, use_rl=False)
    gd.Config(probe_prob=0.1, use_rl=False, probe_pick="random")  # the control needs no critic
