"""DQN's math on hand-computed numbers: TD target, Double DQN, losses, networks, n-step."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tdrl.algos.dqn import Config, build_q_network, dqn_loss, td_target, update
from tdrl.nets import count_parameters
from tdrl.replay import Batch, Sample, UniformSampler, VectorReplay


def test_td_target_three_transitions_terminal_and_truncated():
    # (r, terminated, max_a' Q_φ⁻(s', a')): an ordinary step, a terminal step, a truncated step
    rew = torch.tensor([1.0, 2.0, -1.0])
    terminated = torch.tensor([0.0, 1.0, 0.0])  # the truncated one is NOT terminated
    next_q = torch.tensor([[0.5, 3.0], [10.0, 4.0], [2.0, -7.0]])
    y = td_target(rew, terminated, torch.full((3,), 0.9), next_q)
    # 1 + 0.9·3 = 3.7;  2 (no bootstrap);  −1 + 0.9·2 = 0.8 (truncation still bootstraps)
    torch.testing.assert_close(y, torch.tensor([3.7, 2.0, 0.8]))


def test_double_dqn_target_uses_online_argmax():
    rew, term, disc = torch.zeros(2), torch.zeros(2), torch.ones(2)
    next_q_target = torch.tensor([[1.0, 5.0, 2.0], [4.0, 0.0, 9.0]])
    next_q_online = torch.tensor([[3.0, 0.0, 1.0], [0.0, 8.0, 1.0]])  # argmax: 0 and 1
    y = td_target(rew, term, disc, next_q_target, next_q_online)
    torch.testing.assert_close(y, torch.tensor([1.0, 0.0]))  # not the max 5 and 9
    torch.testing.assert_close(td_target(rew, term, disc, next_q_target), torch.tensor([5.0, 9.0]))


def test_losses_by_hand():
    q, y, w = torch.tensor([1.0, 0.0, 3.0]), torch.tensor([0.5, 2.0, 3.0]), torch.ones(3)
    torch.testing.assert_close(dqn_loss(q, y, w, "mse"), torch.tensor((0.25 + 4.0) / 3))
    # Huber δ=1: 0.5·0.5² = 0.125;  |−2| − 0.5 = 1.5;  0
    torch.testing.assert_close(dqn_loss(q, y, w, "huber"), torch.tensor((0.125 + 1.5) / 3))
    torch.testing.assert_close(dqn_loss(q, y, torch.tensor([2.0, 0.0, 1.0]), "mse"),
                               torch.tensor(0.5 / 3))


def test_update_step_descends_the_lecture_loss():
    torch.manual_seed(0)
    cfg = Config(hidden_sizes=(8,), loss="mse", max_grad_norm=None, lr=1e-2)
    q_net, target = build_q_network(cfg, (3,), 2), build_q_network(cfg, (3,), 2)
    target.load_state_dict(q_net.state_dict())
    opt = torch.optim.SGD(q_net.parameters(), lr=1e-2)
    obs, next_obs = torch.randn(16, 3), torch.randn(16, 3)
    act = torch.randint(0, 2, (16,))
    batch = Batch(obs, act, torch.randn(16), next_obs, torch.zeros(16))
    sample = Sample(batch, torch.full((16,), 0.99), torch.ones(16), torch.arange(16))
    with torch.no_grad():
        y = batch.rew + 0.99 * target(next_obs).max(1).values
        before = ((q_net(obs).gather(1, act[:, None]).squeeze(1) - y) ** 2).mean()
    out = update(q_net, target, opt, sample, cfg)
    torch.testing.assert_close(out["loss/td"], before)  # the loss is exactly (1/N) Σ (Q − y)²
    with torch.no_grad():
        after = ((q_net(obs).gather(1, act[:, None]).squeeze(1) - y) ** 2).mean()
    assert after < before
    assert all(p.grad is None for p in target.parameters())  # φ⁻ gets no gradient


def test_dqn2013_network_shapes_and_parameter_count():
    net = build_q_network(Config(env="ALE/Pong-v5", network="dqn2013"), (4, 84, 84), 6)
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size, c.stride) for c in convs] == [
        (4, 16, (8, 8), (4, 4)), (16, 32, (4, 4), (2, 2))]
    linears = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    assert [(lin.in_features, lin.out_features) for lin in linears] == [(32 * 9 * 9, 256), (256, 6)]
    # 16·4·64+16 + 32·16·16+32 + 2592·256+256 + 256·6+6
    assert count_parameters(net) == 4_112 + 8_224 + 663_808 + 1_542 == 677_686
    x = torch.randint(0, 256, (2, 4, 84, 84), dtype=torch.uint8)
    assert net(x).shape == (2, 6)


def test_nature2015_network_parameter_count():
    net = build_q_network(Config(network="nature2015"), (4, 84, 84), 6)
    # 8,224 + 32,832 + 36,928 + 3136·512+512 + 512·6+6
    assert count_parameters(net) == 8_224 + 32_832 + 36_928 + 1_606_144 + 3_078


def test_dueling_head_mean_advantage_is_zero():
    torch.manual_seed(0)
    net = build_q_network(Config(hidden_sizes=(16, 16), dueling=True), (5,), 3)
    x = torch.randn(7, 5)
    feats = net.features(x)
    q = net(x)
    torch.testing.assert_close(q.mean(dim=1, keepdim=True), net.value(feats))  # mean_a Q = V


def test_n_step_return_by_hand_two_envs():
    # env 0: rewards 1, 2, 3, 4 (no end); env 1: rewards 10, 20 (episode ends), 30, 40
    mem = VectorReplay(100, num_envs=2, obs_shape=(1,))
    mem.n_step = 3
    rews = [(1, 10), (2, 20), (3, 30), (4, 40)]
    ends = [(0, 0), (0, 1), (0, 0), (0, 0)]
    for t, (r, e) in enumerate(zip(rews, ends, strict=True)):
        obs = np.array([[t], [100 + t]], dtype=np.float32)
        mem.add(obs, np.zeros(2), np.array(r, dtype=np.float32), obs + 1,
                np.array(e, dtype=bool), np.zeros(2, dtype=bool))
    g = 0.5
    batch, discount = mem.gather(torch.tensor([0, 1, 3]), g, 3)
    # env 0 from t=0: 1 + .5·2 + .25·3 = 2.75, s' = obs(t=3) = 3, γ³
    # env 1 from t=0: 10 + .5·20 = 20 (ends at t=1, terminated), s' = 102, γ²
    # env 1 from t=1: 20 alone, γ¹
    torch.testing.assert_close(batch.rew, torch.tensor([2.75, 20.0, 20.0]))
    torch.testing.assert_close(batch.next_obs[:, 0], torch.tensor([3.0, 102.0, 102.0]))
    torch.testing.assert_close(batch.terminated, torch.tensor([0.0, 1.0, 1.0]))
    torch.testing.assert_close(discount, torch.tensor([0.125, 0.25, 0.5]))
    # the newest (n−1) steps have no complete window yet
    assert mem.sampleable(torch.arange(8)).tolist() == [True] * 4 + [False] * 4


@pytest.mark.parametrize("bad", [{"tau": 0.0}, {"n_step": 0}, {"eps_end": 1.5},
                                 {"buffer_size": 4, "batch_size": 32}])
def test_config_rejects_bad_values(bad):
    from tdrl.errors import ConfigError

    with pytest.raises(ConfigError):
        Config(**bad)


@pytest.mark.parametrize("double", [False, True])
def test_round_with_shared_targets_equals_one_update_at_a_time(double):
    """_train_round's batched y (one φ⁻ forward per copy interval) changes nothing."""
    from tdrl.algos.dqn import _optimizer, _train_round

    cfg = Config(hidden_sizes=(16,), batch_size=8, target_update_interval=3, lr=1e-2,
                 double=double)
    results = []
    for share in (True, False):
        torch.manual_seed(0)
        q_net, target = build_q_network(cfg, (3,), 2), build_q_network(cfg, (3,), 2)
        target.load_state_dict(q_net.state_dict())
        mem = VectorReplay(100, 1, (3,))
        rng = np.random.default_rng(0)
        for _ in range(50):
            mem.add(rng.normal(size=(1, 3)), rng.integers(2, size=1), rng.normal(size=1),
                    rng.normal(size=(1, 3)), rng.random(1) < 0.2, np.zeros(1, bool))
        sampler = UniformSampler(mem, seed=1)
        if share:
            _train_round(q_net, target, _optimizer(cfg, q_net), sampler, cfg, 7, 1)
        else:  # the same minibatches, one update and one target forward at a time
            opt = _optimizer(cfg, q_net)
            big = sampler.sample(7 * 8, cfg.gamma, 1)
            for i in range(7):
                sl = slice(8 * i, 8 * (i + 1))
                s = Sample(Batch(*(t[sl] for t in big.batch)), big.discount[sl],
                           None, big.idx[sl])
                update(q_net, target, opt, s, cfg)
                if (1 + i + 1) % 3 == 0:
                    target.load_state_dict(q_net.state_dict())
        results.append([p.detach().clone() for p in q_net.parameters()])
    for a, b in zip(*results, strict=True):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("kind", ["huber", "mse"])
@pytest.mark.parametrize("weighted", [False, True])
def test_hand_written_backprop_equals_autograd(kind, weighted):
    from tdrl.algos.dqn import dqn_loss
    from tdrl.fast import mlp_loss_and_grads

    torch.manual_seed(0)
    net = build_q_network(Config(hidden_sizes=(16, 8)), (3,), 4)
    assert net.relu_mlp is not None and len(net.relu_mlp) == 3
    obs, act, y = torch.randn(10, 3), torch.randint(0, 4, (10, 1)), 3.0 * torch.randn(10)
    w = torch.rand(10) if weighted else None  # large |δ| too: Huber's clipped branch is hit
    q_sa = net(obs).gather(1, act).squeeze(1)
    loss = dqn_loss(q_sa, y, w, kind)
    expected = torch.autograd.grad(loss, list(net.parameters()))
    loss_h, q_sa_h, grads = mlp_loss_and_grads(net.relu_mlp, obs, act, y, w, kind, dqn_loss)
    torch.testing.assert_close(loss_h, loss.detach())
    torch.testing.assert_close(q_sa_h, q_sa.detach())
    assert [g.shape for g in grads] == [g.shape for g in expected]
    for g, e in zip(grads, expected, strict=True):
        torch.testing.assert_close(g, e, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("kind", ["huber", "mse"])
def test_hand_written_backprop_of_stacked_seeds_equals_autograd(kind):
    """K = 3 seeds' Q-networks stacked (`--seeds`): one loss per seed, and each seed's gradient
    of the sum is its own, in its parameter's layout."""
    from tdrl.algos.dqn import StackedQNetwork, dqn_loss
    from tdrl.fast import mlp_loss_and_grads

    torch.manual_seed(0)
    net = StackedQNetwork([build_q_network(Config(hidden_sizes=(16, 8)), (3,), 4)
                           for _ in range(3)])
    assert net.relu_mlp is not None and len(net.relu_mlp) == 3
    obs, act, y = torch.randn(3, 10, 3), torch.randint(0, 4, (3, 10, 1)), 3.0 * torch.randn(3, 10)
    q_sa = net(obs).gather(-1, act).squeeze(-1)
    loss = dqn_loss(q_sa, y, None, kind)  # (3,)
    expected = torch.autograd.grad(loss.sum(), list(net.parameters()))
    loss_h, q_sa_h, grads = mlp_loss_and_grads(net.relu_mlp, obs, act, y, None, kind, dqn_loss)
    torch.testing.assert_close(loss_h, loss.detach())
    torch.testing.assert_close(q_sa_h, q_sa.detach())
    for g, e, p in zip(grads, expected, net.parameters(), strict=True):
        torch.testing.assert_close(g, e, rtol=1e-6, atol=1e-7)
        assert g.stride() == p.stride()  # the fused optimiser step needs no copy


def test_only_plain_relu_mlps_take_the_hand_written_path():
    assert build_q_network(Config(hidden_sizes=(8,), dueling=True), (3,), 2).relu_mlp is None
    assert build_q_network(Config(network="dqn2013"), (4, 84, 84), 6).relu_mlp is None
    assert build_q_network(Config(hidden_sizes=(8,)), (3,), 2).relu_mlp is not None  # no features


def test_numpy_acting_policy_equals_torch_and_follows_updates():
    from tdrl.algos.dqn import greedy_actions
    from tdrl.fast import numpy_greedy

    torch.manual_seed(0)
    net = build_q_network(Config(hidden_sizes=(32, 32)), (4,), 3)
    act = numpy_greedy(net.relu_mlp, torch.device("cpu"))
    assert act is not None
    obs = np.random.default_rng(0).normal(size=(200, 4)).astype(np.float32)
    np.testing.assert_array_equal(act(obs), greedy_actions(net, obs, torch.device("cpu")))
    with torch.no_grad():  # an in-place update of φ (as the optimiser does) is seen at once
        net.relu_mlp[-1].bias.copy_(torch.tensor([0.0, 1e3, 0.0]))
    assert (act(obs) == 1).all()
