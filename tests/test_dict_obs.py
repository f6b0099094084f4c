"""Dict observations: packing (hand-computed), the encoder's cut back into keys, every deep
algorithm training on `tdrl/PointGoal-v0`, and the loaded policy taking dicts and batches."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import tdrl
from tdrl.cli import main
from tdrl.encoders import DictEncoder
from tdrl.envs.dict_obs import PackDictObservation, PackedDictBox, obs_layout, pack
from tdrl.envs.spaces import Spaces, check_spaces
from tdrl.envs.vector import make_vec_env
from tdrl.errors import UserError

SPACE = gym.spaces.Dict({
    "pos": gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
    "mode": gym.spaces.Discrete(3, start=1),
    "flags": gym.spaces.MultiBinary(2),
    "cam": gym.spaces.Box(0, 255, (5, 6, 3), np.uint8),  # channels last
})


def test_pack_is_the_keys_in_order_flattened_with_one_hot_discrete() -> None:
    layout = obs_layout(SPACE)
    assert [k.name for k in layout] == list(SPACE.spaces)  # gymnasium sorts a dict's keys
    assert [(k.name, k.kind, k.size) for k in layout] == [
        ("cam", "image", 90), ("flags", "vector", 2), ("mode", "onehot", 3), ("pos", "vector", 2)]
    cam = np.arange(90, dtype=np.uint8).reshape(5, 6, 3)
    obs = {"pos": np.array([0.5, -0.25], np.float32), "mode": 2,
           "flags": np.array([1, 0], np.int8), "cam": cam}
    expected = np.concatenate([cam.ravel(), [1, 0], [0, 1, 0], [0.5, -0.25]]).astype(np.float32)
    np.testing.assert_array_equal(pack(layout, obs), expected)
    batch = {k: np.stack([v, v]) if k != "mode" else np.array([2, 3]) for k, v in obs.items()}
    packed = pack(layout, batch)
    assert packed.shape == (2, 97)
    np.testing.assert_array_equal(packed[0], expected)
    np.testing.assert_array_equal(packed[1, 92:95], [0, 0, 1])  # mode 3 = the last of {1, 2, 3}


def test_packed_space_bounds_and_bad_dicts_are_one_line() -> None:
    box = PackedDictBox.of(SPACE)
    assert box.shape == (97,) and box.dtype == np.float32
    assert box.low[0] == 0 and box.high[0] == 255 and box.high[95] == 1.0 and box.low[95] == -1.0
    with pytest.raises(UserError, match="lacks the key"):
        pack(box.layout, {"pos": np.zeros(2)})
    nested = gym.spaces.Dict({"a": gym.spaces.Dict({"b": gym.spaces.Discrete(2)})})
    with pytest.raises(UserError, match="observation key 'a'"):
        obs_layout(nested)


def test_the_encoder_sends_each_image_key_through_its_cnn_channels_first() -> None:
    layout = obs_layout(SPACE)
    encoder = DictEncoder(layout)
    x = torch.as_tensor(pack(layout, SPACE.sample()))[None]
    features = encoder(x)
    assert features.shape == (1, 256 + 2 + 3 + 2) == (1, encoder.out_dim)
    cam = x[:, :90].reshape(1, 5, 6, 3).permute(0, 3, 1, 2) / 255.0
    torch.testing.assert_close(features[:, :256], encoder.images["cam"](cam))
    torch.testing.assert_close(features[:, 256:], x[:, 90:])


def test_spaces_keep_the_layout_through_a_checkpoint_and_vector_envs() -> None:
    envs = make_vec_env("tdrl/PointGoal-v0", 2, {"image": True})
    spaces = check_spaces(envs.single_observation_space, envs.single_action_space, "ppo", "pg",
                          actions="either", observations="any")
    assert [k.name for k in spaces.image_keys] == ["image"] and spaces.obs_shape == (3894,)
    assert Spaces.from_state(spaces.as_state()) == spaces
    env = PackDictObservation(gym.make("tdrl/PointGoal-v0"))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (6,) and env.observation_space.contains(obs)


QUIET = {"progress": False, "verbose": False, "checkpoint_every": 0}


@pytest.mark.parametrize("algo,kwargs,params,better_than", [
    ("sac", {}, {"total_steps": 1_500, "learning_starts": 300, "actor_hidden": (64, 64),
                 "critic_hidden": (64, 64)}, -25.0),
    ("td3", {}, {"total_steps": 3_000, "learning_starts": 300, "actor_hidden": (64, 64),
                 "critic_hidden": (64, 64)}, -25.0),
    ("ddpg", {}, {"total_steps": 3_000, "learning_starts": 300, "actor_hidden": (64, 64),
                  "critic_hidden": (64, 64)}, -25.0),
    ("dqn", {"discrete": True}, {"total_steps": 8_000, "hidden_sizes": (64, 64), "lr": 1e-3,
                                 "target_update_interval": 250}, -25.0),
    ("ppo", {}, {"total_steps": 20_480, "n_steps": 256, "num_envs": 4, "hidden": (64, 64)},
     -25.0),
])
def test_every_deep_algorithm_learns_a_dict_observation_env(tmp_path: Path, algo: str,
                                                           kwargs: dict, params: dict,
                                                           better_than: float) -> None:
    """Going to the goal scores −5.5 per episode; a policy blind to the desired_goal key scores
    at best −39 (heading for the centre), at random −53."""
    result = tdrl.train(algo, "tdrl/PointGoal-v0", run_dir=tmp_path / algo, env_kwargs=kwargs,
                        eval_episodes=20, **QUIET, **params)
    assert result.summary["eval_return_mean"] > better_than, result.summary


def test_image_keys_train_evaluate_and_load_as_dicts_and_batches(tmp_path: Path) -> None:
    """PPO and DQN send the image key through a CNN; the loaded policy takes raw dicts."""
    for algo, kwargs, params in (
            ("ppo", {"image": True}, {"total_steps": 256, "n_steps": 64, "hidden": (16,)}),
            ("dqn", {"image": True, "discrete": True}, {"total_steps": 300, "learning_starts": 100,
                                                        "hidden_sizes": (16,)})):
        run = tdrl.train(algo, "tdrl/PointGoal-v0", run_dir=tmp_path / algo, env_kwargs=kwargs,
                         eval_episodes=1, **QUIET, **params)
        _, _, policy = tdrl.load(run.run_dir)
        env = gym.make("tdrl/PointGoal-v0", **kwargs)
        obs, _ = env.reset(seed=1)
        one = policy(obs)
        batch = {k: np.stack([v, v, v]) for k, v in obs.items()}
        many = policy(batch)
        assert np.asarray(many).shape[0] == 3
        np.testing.assert_allclose(np.asarray(many)[0], one, atol=1e-6)
        assert env.action_space.contains(one if algo == "dqn" else np.asarray(one, np.float32))
        assert tdrl.evaluate(run.run_dir, episodes=2)["episodes"] == 2


@pytest.mark.parametrize("algo", ["sac", "td3", "ddpg"])
def test_actor_critics_send_image_keys_through_their_own_cnns(algo: str, tmp_path: Path) -> None:
    """Actor and each critic read the image through a CNN of their own; the critics' CNNs
    learn from the TD loss (they move), and the loaded policy takes the raw dict."""
    import dataclasses

    from tdrl.algos import ddpg, sac, td3

    module = {"sac": sac, "td3": td3, "ddpg": ddpg}[algo]
    envs = make_vec_env("tdrl/PointGoal-v0", 1, {"image": True})
    spaces = check_spaces(envs.single_observation_space, envs.single_action_space, algo, "pg",
                          actions="box")
    cfg = dataclasses.replace(module.Config(), actor_hidden=(16,), critic_hidden=(16,))
    learner = {"sac": sac.SAC, "td3": td3.TD3, "ddpg": ddpg.DDPG}[algo](cfg, spaces)
    n_critics = 1 if algo == "ddpg" else 2
    assert len(learner.critic.encoders) == n_critics
    before = [e.images["image"][1].weight.clone() for e in learner.critic.encoders]
    from tdrl.replay import ReplayBuffer

    buffer = ReplayBuffer(64, (spaces.obs_dim,), (2,), seed=0)
    obs, _ = envs.reset(seed=0)
    for _ in range(64):
        act = np.random.default_rng(0).uniform(-1, 1, (1, 2)).astype(np.float32)
        nxt, rew, term, _, _ = envs.step(act)
        buffer.add(obs, act, rew, nxt, term)
        obs = nxt
    for _ in range(2):
        learner.update(buffer.sample(16))
    for b, e in zip(before, learner.critic.encoders, strict=True):
        assert not torch.equal(b, e.images["image"][1].weight)
    run = tdrl.train(algo, "tdrl/PointGoal-v0", run_dir=tmp_path / algo,
                     env_kwargs={"image": True}, total_steps=120, learning_starts=60,
                     batch_size=8, buffer_size=200, actor_hidden=(16,), critic_hidden=(16,),
                     eval_episodes=1,
                     **QUIET)
    _, _, policy = tdrl.load(run.run_dir)
    obs = gym.make("tdrl/PointGoal-v0", image=True).reset(seed=0)[0]
    assert np.asarray(policy(obs)).shape == (2,)


def test_stacked_seeds_refuse_image_keys_in_one_line(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    code = main(["train", "sac", "--env", "tdrl/PointGoal-v0", "--env-kwargs", "image=true",
                 "--seeds", "0-1", "--total-steps", "100", "--learning-starts", "50",
                 "--buffer-size", "300", "--batch-size", "8", "--run-dir", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "image keys" in err[0], err


def test_a_buffer_larger_than_the_memory_is_one_line_before_any_allocation(tmp_path: Path,
                                                                          capsys) -> None:  # type: ignore[no-untyped-def]
    """SAC's default 1M transitions of a 36×36×3 image key would need 31 GB."""
    from tdrl.replay.uniform import physical_memory

    total = physical_memory()
    if total is None:
        pytest.skip("the OS does not report its memory")
    capacity = int(total / (2 * 4 * 3894)) + 1  # more than all of it
    code = main(["train", "sac", "--env", "tdrl/PointGoal-v0", "--env-kwargs", "image=true",
                 "--buffer-size", str(capacity), "--total-steps", "100",
                 "--learning-starts", "50", "--run-dir", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "pass --buffer-size" in err[0], err


def test_point_goal_reference_scores_as_documented() -> None:
    """The scores docs/environments.md and the env's docstring quote, over 200 episodes:
    random −53, heading for the centre (blind to the goal) −39, straight to the goal −5.5."""
    from tdrl.evaluation import evaluate_policy

    rng = np.random.default_rng(0)
    policies = {
        # (policy, documented score, tolerance): the random draws move its mean by ~1
        "random": (lambda o: rng.uniform(-1, 1, 2).astype(np.float32), -53.0, 2.0),
        "centre": (lambda o: np.clip(-10 * o["observation"], -1, 1).astype(np.float32), -39.4,
                   0.5),
        "goal": (lambda o: np.clip(10 * (o["desired_goal"] - o["observation"]), -1, 1)
                 .astype(np.float32), -5.5, 0.5),
    }
    for name, (policy, documented, tolerance) in policies.items():
        score = evaluate_policy(gym.make("tdrl/PointGoal-v0"), policy, 200)["return_mean"]
        assert abs(score - documented) < tolerance, (name, score)
