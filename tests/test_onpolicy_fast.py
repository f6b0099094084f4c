"""The speed paths of the on-policy code compute what the plain paths compute.

The collector's per-step forward without module calls, its batched log π / V after the rollout,
and PPO's flat parameter buffer are pure reorganisations: each test runs both ways and compares.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from torch import nn

from tdrl.envs.spaces import Spaces, check_spaces
from tdrl.envs.vector import make_vec_env
from tdrl.fast import FlatParameters, inference_forward
from tdrl.fast import step as adam_step
from tdrl.loops.onpolicy import Collector, RunningMeanStd
from tdrl.onpolicy import backward_recursion, make_policy, make_value


def space_info(obs_space, act_space, env_id):  # type: ignore[no-untyped-def]
    return check_spaces(obs_space, act_space, "vpg", env_id, actions="either")

def SpaceInfo(obs_dim, discrete, act_dim, low, high):  # type: ignore[no-untyped-def]
    if discrete:
        return Spaces((obs_dim,), n_actions=act_dim)
    return Spaces((obs_dim,), act_low=tuple(low), act_high=tuple(high))


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_inference_forward_is_the_module_function(activation: str) -> None:
    torch.manual_seed(0)
    value = make_value(5, (16, 8), activation)
    x = torch.randn(7, 5)
    with torch.no_grad():
        torch.testing.assert_close(inference_forward(value)(x), value(x))
        torch.testing.assert_close(inference_forward(value)(x[:1]), value(x[:1]))


def test_inference_forward_falls_back_to_the_module_for_other_layers() -> None:
    net = nn.Sequential(nn.Linear(3, 4), nn.LayerNorm(4), nn.Linear(4, 1))
    assert inference_forward(net) is net
    single = nn.Linear(3, 2)
    x = torch.randn(4, 3)
    with torch.no_grad():
        torch.testing.assert_close(inference_forward(single)(x), single(x))


@pytest.mark.parametrize("discrete", [True, False])
def test_sampler_draws_the_actions_sample_draws(discrete: bool) -> None:
    torch.manual_seed(0)
    info = SpaceInfo(4, discrete, 3, [] if discrete else [-1.0] * 3, [] if discrete else [1.0] * 3)
    policy = make_policy(info, (32, 32), "tanh", log_std_init=-0.5, ortho_init=False)
    obs = torch.randn(500, 4)
    with torch.no_grad():
        act, logp = policy.sample(obs, torch.Generator().manual_seed(3))
        drawn = policy.sampler()(obs, torch.Generator().manual_seed(3))
        if discrete:
            # inverse-CDF on softmax vs exp(log_softmax): equal but for ties at float precision
            assert (drawn == act).float().mean() > 0.99
        else:
            torch.testing.assert_close(drawn, act)
            torch.testing.assert_close(policy.log_prob_entropy(obs, drawn)[0], logp)


def test_collector_batched_logp_and_values_match_per_step_evaluation() -> None:
    envs = make_vec_env("Pendulum-v1", 2)
    info = space_info(envs.single_observation_space, envs.single_action_space, "Pendulum-v1")
    collector = Collector(envs, info, seed=0, normalize_observations=True,
                          normalize_returns=True, gamma=0.99)
    collector.reset(0)
    torch.manual_seed(0)
    policy = make_policy(info, (32, 32), "tanh", log_std_init=-0.5)
    value = make_value(info.obs_dim, (32, 32), "tanh")
    ro = collector.collect(policy, value, 210, torch.Generator().manual_seed(0),
                           complete_episodes=False)  # crosses the 200-step time limit
    with torch.no_grad():
        for t in (0, 57, 209):
            torch.testing.assert_close(ro.logp[t], policy.log_prob_entropy(ro.obs[t], ro.act[t])[0])
            torch.testing.assert_close(ro.values[t], value(ro.obs[t]).squeeze(-1))
    assert ro.truncated[199].eq(1.0).all() and ro.truncated.sum() == 2
    assert ro.final_values[199].ne(0.0).all() and ro.final_values.ne(0.0).sum() == 2
    assert ro.last_values.shape == (2,)


def _nets() -> tuple[nn.Module, nn.Module]:
    torch.manual_seed(0)
    info = SpaceInfo(4, False, 2, [-1.0, -1.0], [1.0, 1.0])
    return make_policy(info, (16, 16), "relu", ortho_init=False), make_value(4, (16, 16), "relu")


def _loss(policy: nn.Module, value: nn.Module, obs: torch.Tensor) -> torch.Tensor:
    logp, _ = policy.log_prob_entropy(obs, torch.ones(obs.shape[0], 2))
    return -logp.mean() + value(obs).square().mean()


def test_flat_parameters_same_state_gradients_and_adam_steps() -> None:
    policy, value = _nets()
    ref_policy, ref_value = copy.deepcopy(policy), copy.deepcopy(value)
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    flat = FlatParameters([policy, value])
    for k, v in policy.state_dict().items():  # same keys, shapes and values as before
        torch.testing.assert_close(v, before[k])
    opt = torch.optim.Adam([flat.param], lr=1e-2, fused=True)
    ref_params = [*ref_policy.parameters(), *ref_value.parameters()]
    ref_opt = torch.optim.Adam(ref_params, lr=1e-2)
    gen = torch.Generator().manual_seed(0)
    for _ in range(3):
        obs = torch.randn(8, 4, generator=gen)
        flat.zero_grad()
        _loss(policy, value, obs).backward()
        norm = flat.clip_grad_norm(0.5)
        ref_opt.zero_grad()
        _loss(ref_policy, ref_value, obs).backward()
        ref_norm = nn.utils.clip_grad_norm_(ref_params, 0.5)
        torch.testing.assert_close(norm, ref_norm)
        for p, q in zip([*policy.parameters(), *value.parameters()], ref_params, strict=True):
            torch.testing.assert_close(p.grad, q.grad)  # backward accumulated into the buffer
        opt.step()
        ref_opt.step()
    for p, q in zip([*policy.parameters(), *value.parameters()], ref_params, strict=True):
        torch.testing.assert_close(p, q)
    # loading a state dict writes into the buffer the optimiser steps
    value.load_state_dict(ref_value.state_dict())
    assert value[0].weight.data_ptr() == flat.param[policy_size(policy):].data_ptr()


def policy_size(policy: nn.Module) -> int:
    return sum(p.numel() for p in policy.parameters())


def test_adam_step_is_opt_step() -> None:
    torch.manual_seed(0)
    p, q = nn.Parameter(torch.randn(300)), nn.Parameter(torch.randn(300))
    with torch.no_grad():
        q.copy_(p)
    opt_p = torch.optim.Adam([p], lr=1e-2, eps=1e-5, fused=True)
    opt_q = torch.optim.Adam([q], lr=1e-2, eps=1e-5, fused=True)
    for i in range(4):
        g = torch.randn(300)
        p.grad, q.grad = g.clone(), g.clone()
        opt_p.step()
        adam_step(opt_q)  # the first call creates the state through opt.step()
        if i == 2:
            for opt in (opt_p, opt_q):
                opt.param_groups[0]["lr"] = 3e-3  # annealing is read each call
    torch.testing.assert_close(q, p)
    assert float(opt_q.state[q]["step"]) == 4.0
    torch.testing.assert_close(opt_q.state[q]["exp_avg_sq"], opt_p.state[p]["exp_avg_sq"])


def test_running_mean_std_one_row_at_a_time_matches_numpy() -> None:
    x = np.random.default_rng(0).normal(3.0, 2.0, size=(50, 4))
    rows, batch = RunningMeanStd((4,)), RunningMeanStd((4,))
    for row in x:
        rows.update(row[None])
    batch.update(x)
    np.testing.assert_allclose(rows.mean, batch.mean, rtol=1e-12)
    np.testing.assert_allclose(rows.var, batch.var, rtol=1e-10)
    np.testing.assert_allclose(rows.mean, x.mean(0), rtol=1e-5)
    np.testing.assert_allclose(rows.var, x.var(0), rtol=1e-4)
    scalar = RunningMeanStd(())
    for v in x[:, 0]:
        scalar.update(np.array([v]))
    assert scalar.var.shape == () and np.isclose(scalar.var, x[:, 0].var(), rtol=1e-4)


def test_backward_recursion_is_the_torch_loop() -> None:
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(300, 3, generator=gen)
    decay = 0.95 * (torch.rand(300, 3, generator=gen) > 0.02).float()  # episode ends inside
    expected = torch.empty_like(x)
    running = torch.zeros(3)
    for t in range(299, -1, -1):
        running = x[t] + decay[t] * running
        expected[t] = running
    assert torch.equal(backward_recursion(x, decay), expected)


def test_per_tensor_adam_state_of_older_checkpoints_loads_into_the_flat_buffer() -> None:
    policy, value = _nets()
    params = [*policy.parameters(), *value.parameters()]
    opt = torch.optim.Adam(params, lr=1e-2, eps=1e-5, fused=True)
    gen = torch.Generator().manual_seed(0)
    for _ in range(2):
        opt.zero_grad()
        _loss(policy, value, torch.randn(8, 4, generator=gen)).backward()
        opt.step()
    old_state = copy.deepcopy(opt.state_dict())
    flat_policy, flat_value = copy.deepcopy(policy), copy.deepcopy(value)
    flat = FlatParameters([flat_policy, flat_value])
    flat_opt = torch.optim.Adam([flat.param], lr=1e-2, eps=1e-5, fused=True)
    flat_opt.load_state_dict(flat.optimizer_state(old_state))
    obs = torch.randn(8, 4, generator=gen)
    opt.zero_grad()
    _loss(policy, value, obs).backward()
    opt.step()
    flat.zero_grad()
    _loss(flat_policy, flat_value, obs).backward()
    adam_step(flat_opt)
    for p, q in zip([*flat_policy.parameters(), *flat_value.parameters()], params, strict=True):
        torch.testing.assert_close(p, q)
    flat_state = flat_opt.state_dict()
    assert flat.optimizer_state(flat_state) is flat_state  # a flat state passes through
