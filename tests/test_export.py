"""`tdrl export`: the ONNX and TorchScript files act as the tdrl policy does, on raw observations."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

import tdrl
from tdrl import checkpoint
from tdrl.cli import main
from tdrl.envs import make_env

OFF = {"total_steps": 300, "learning_starts": 100, "batch_size": 32, "buffer_size": 1_000,
       "eval_episodes": 1, "log_every": 100, "checkpoint_every": 0}
AC = OFF | {"actor_hidden": (16, 16), "critic_hidden": (16, 16), "precision": "fp32"}
ON = {"total_steps": 256, "n_steps": 64, "hidden": (16, 16), "eval_episodes": 1,
      "log_every": 64, "checkpoint_every": 0}
# (env, config): Pendulum's actions live in [-2, 2], so rescaling and clipping are exercised;
# the on-policy runs normalise observations, so the frozen normaliser is too
RUNS: dict[str, tuple[str, dict[str, Any]]] = {
    "dqn": ("CartPole-v1", OFF | {"hidden_sizes": (16, 16)}),
    "ddpg": ("Pendulum-v1", AC),
    "td3": ("Pendulum-v1", AC),
    "sac": ("Pendulum-v1", AC),
    "vpg": ("CartPole-v1", ON | {"normalize_obs": True}),
    "ppo": ("Pendulum-v1", ON | {"normalize_obs": True, "batch_size": 32, "n_epochs": 1}),
}

DISCRETE = {"dqn", "vpg"}


class Runs:
    """One tiny training run per algorithm, made on first use and shared by the tests."""

    def __init__(self, root: Path):
        self.root, self.dirs = root, {}

    def __getitem__(self, algo: str) -> Path:
        if algo not in self.dirs:
            env, kw = RUNS[algo]
            self.dirs[algo] = tdrl.train(algo, env, run_dir=self.root / algo, progress=False,
                                         verbose=False, use_preset=False, **kw).run_dir
        return self.dirs[algo]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Runs:
    return Runs(tmp_path_factory.mktemp("runs"))


def _observations(run_dir: Path, n: int = 7) -> np.ndarray:
    """Random raw observations, wider than the training data so that clipping matters."""
    _, cfg, _ = tdrl.load(run_dir)
    env = make_env(cfg.env)
    shape = env.observation_space.shape
    env.close()
    return (3.0 * np.random.default_rng(0).normal(size=(n, *shape))).astype(np.float32)


def _reference(run_dir: Path, obs: np.ndarray) -> np.ndarray:
    _, _, policy = tdrl.load(run_dir)
    return np.stack([np.asarray(policy(o)) for o in obs])


@pytest.mark.parametrize("algo", list(RUNS))
def test_onnx_and_torchscript_match_the_tdrl_policy(algo: str, runs: Runs,
                                                    tmp_path: Path) -> None:
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    run_dir = runs[algo]
    obs = _observations(run_dir)
    expected = _reference(run_dir, obs)
    assert main(["export", str(run_dir), "--format", "onnx", "--out", "p.onnx"]) == 0
    assert main(["export", str(run_dir), "--format", "torchscript", "--out", "p.pt"]) == 0

    session = ort.InferenceSession("p.onnx", providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["obs"]
    assert [o.name for o in session.get_outputs()] == ["action"]
    scripted = torch.jit.load("p.pt")
    for batch in (obs, obs[:1]):  # the batch axis is dynamic: 7 rows, then 1
        onnx_act = session.run(["action"], {"obs": batch})[0]
        ts_act = scripted(torch.from_numpy(batch)).numpy()
        for got in (onnx_act, ts_act):
            assert got.shape == expected[: len(batch)].shape
            if algo in DISCRETE:  # the same action index
                np.testing.assert_array_equal(got, expected[: len(batch)])
            else:
                np.testing.assert_allclose(got, expected[: len(batch)], atol=1e-5, rtol=0)


def test_the_exported_graph_contains_the_rescaling_and_the_normaliser(runs: Runs):
    """A network output of 0 is the middle of Pendulum's [-2, 2] action box, not 0 by accident:
    the rescale and the normaliser are buffers of the module, i.e. inside the exported graph."""
    from tdrl.export import policy_module

    model, _, _ = policy_module(checkpoint.load(checkpoint.latest_checkpoint(runs["td3"] / "checkpoints")))
    buffers = dict(model.named_buffers())
    assert torch.equal(buffers["rescale.low"], torch.tensor([-2.0]))
    model, _, _ = policy_module(checkpoint.load(checkpoint.latest_checkpoint(runs["ppo"] / "checkpoints")))
    assert "normalize.mean" in dict(model.named_buffers())


def test_tabular_runs_and_bad_formats_are_one_line_errors(capsys, runs: Runs):
    assert main(["train", "q_iteration", "--run-dir", "q", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["export", "q", "--out", "q.onnx"]) == 2
    err = capsys.readouterr().err
    assert "q_iteration cannot be exported" in err and err.count("\n") == 1
    assert main(["export", str(runs["dqn"]), "--format", "tflite", "--out", "x"]) == 2
    assert "unknown export format 'tflite'" in capsys.readouterr().err


def test_atari_q_network_takes_uint8_frame_stacks(tmp_path: Path) -> None:
    """DQN's image network: the exported `obs` is the uint8 (batch, 4, 84, 84) stack the policy
    sees, and the 1/255 scaling happens inside the graph."""
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    from tdrl.algos import dqn
    from tdrl.config import to_dict
    from tdrl.envs.spaces import Spaces
    from tdrl.export import export_policy

    torch.manual_seed(0)
    cfg = dqn.Config(env="ALE/Pong-v5", network="dqn2013")
    spaces = Spaces(obs_shape=(4, 84, 84), obs_dtype="uint8", n_actions=6)
    q_net = dqn.build_q_network(cfg, spaces.obs_shape, spaces.act_dim)
    path = checkpoint.save(tmp_path / "step_0.pt", "dqn", 0,
                           {"spaces": spaces.as_state(), "q_net": q_net.state_dict()}, to_dict(cfg))
    export_policy(path, tmp_path / "pong.onnx", "onnx")
    frames = np.random.default_rng(0).integers(0, 256, (5, 4, 84, 84), dtype=np.uint8)
    session = ort.InferenceSession(str(tmp_path / "pong.onnx"), providers=["CPUExecutionProvider"])
    assert session.get_inputs()[0].type == "tensor(uint8)"
    policy = dqn.load_policy(checkpoint.load(path))
    expected = np.array([policy(f) for f in frames])
    np.testing.assert_array_equal(session.run(["action"], {"obs": frames})[0], expected)


@pytest.mark.parametrize("algo", ["ppo", "vpg"])
def test_image_policies_of_ppo_and_vpg_export_with_uint8_frames(algo: str, tmp_path: Path) -> None:
    """The Nature CNN policy: `obs` is the uint8 (batch, 4, 84, 84) stack, scaled in the graph."""
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    from tdrl.config import to_dict
    from tdrl.envs.spaces import Spaces
    from tdrl.onpolicy import make_policy
    from tdrl.registry import get_algo

    torch.manual_seed(0)
    spec = get_algo(algo)
    cfg = spec.config_cls()(env="ALE/Pong-v5")
    spaces = Spaces(obs_shape=(4, 84, 84), obs_dtype="uint8", n_actions=6)
    policy = make_policy(spaces, cfg.hidden, cfg.activation)
    state = {"spaces": spaces.as_state(), "agent": {"policy": policy.state_dict()},
             "collector": {"obs_rms": None}}
    path = checkpoint.save(tmp_path / "step_0.pt", algo, 0, state, to_dict(cfg))
    frames = np.random.default_rng(0).integers(0, 256, (5, 4, 84, 84), dtype=np.uint8)
    expected = spec.policy_loader()(checkpoint.load(path))(frames)
    assert main(["export", str(path), "--format", "onnx", "--out", str(tmp_path / "p.onnx")]) == 0
    session = ort.InferenceSession(str(tmp_path / "p.onnx"), providers=["CPUExecutionProvider"])
    assert session.get_inputs()[0].type == "tensor(uint8)"
    np.testing.assert_array_equal(session.run(["action"], {"obs": frames})[0], expected)
    main(["export", str(path), "--format", "torchscript", "--out", str(tmp_path / "p.pt")])
    scripted = torch.jit.load(str(tmp_path / "p.pt"))
    np.testing.assert_array_equal(scripted(torch.from_numpy(frames)).numpy(), expected)


@pytest.mark.parametrize("algo,kwargs,params", [
    ("ppo", {"image": True}, {"total_steps": 128, "n_steps": 64, "hidden": (16,)}),
    ("dqn", {"discrete": True}, {"total_steps": 200, "learning_starts": 100,
                                 "hidden_sizes": (16,)}),
    ("sac", {"image": True}, {"total_steps": 120, "learning_starts": 60, "batch_size": 8,
                              "buffer_size": 200, "actor_hidden": (16,),
                              "critic_hidden": (16,)}),
])
def test_dict_observations_export_one_input_per_key(algo: str, kwargs: dict, params: dict,
                                                    tmp_path: Path) -> None:
    """Inputs named as the Dict's keys, raw as the env gives them; the graph packs them."""
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    run = tdrl.train(algo, "tdrl/PointGoal-v0", run_dir=tmp_path / "run", env_kwargs=kwargs,
                     progress=False, verbose=False, eval_episodes=0, checkpoint_every=0, **params)
    env = make_env("tdrl/PointGoal-v0", **kwargs)
    env.observation_space.seed(0)
    samples = [env.observation_space.sample() for _ in range(6)]
    batch = {k: np.stack([o[k] for o in samples]) for k in samples[0]}
    _, _, policy = tdrl.load(run.run_dir)
    expected = np.asarray(policy(batch))
    assert main(["export", str(run.run_dir), "--out", str(tmp_path / "p.onnx")]) == 0
    session = ort.InferenceSession(str(tmp_path / "p.onnx"), providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    assert names == list(env.observation_space.spaces)
    got = session.run(["action"], dict(batch))[0]
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)
    main(["export", str(run.run_dir), "--format", "torchscript", "--out", str(tmp_path / "p.pt")])
    scripted = torch.jit.load(str(tmp_path / "p.pt"))
    out = scripted(*(torch.from_numpy(np.asarray(batch[k])) for k in names)).numpy()
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-5)
