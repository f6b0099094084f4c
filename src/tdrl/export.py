"""Ship a trained policy: ONNX or TorchScript files that map raw env observations to env actions.

    tdrl export RUN --format onnx --out policy.onnx
    tdrl export RUN --format torchscript --out policy.pt

The exported graph is the deterministic policy `tdrl eval` runs — greedy argmax (DQN), μ_θ(s)
(DDPG, TD3), tanh(μ_θ(s)) (SAC), argmax / mean (VPG, PPO) — with the observation normaliser and
the action rescaling baked in: input `obs` (batch, *obs_shape), output `action` (batch,) for
Discrete or (batch, |A|) for Box actions, the batch axis dynamic. For Atari, `obs` is the stack of
preprocessed frames tdrl's wrappers produce (uint8, (batch, 4, 84, 84)), not the raw screen;
image observations of VPG and PPO are uint8 (batch, C, H, W) as the env gives them. For a Dict
observation space the graph has one input per key, named as the key, in the space's order: Box
keys as the env gives them (batch, *shape), Discrete keys as integers (batch,); the graph packs
them as training did (`tdrl.envs.dict_obs`).
"""

from __future__ import annotations

import contextlib
import logging
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from tdrl import checkpoint
from tdrl.errors import UserError

Format = Literal["onnx", "torchscript"]
FORMATS: tuple[Format, ...] = ("onnx", "torchscript")


# ---- the algorithms' networks: every import of algorithm internals lives in this block ----
# The training core moves between modules; re-point a name here and nothing else changes.


def _actor_critic_parts() -> Any:
    """(learner_state, deterministic_actor, SquashedGaussianActor) of DDPG / TD3 / SAC."""
    from tdrl.algos.sac import SquashedGaussianActor
    from tdrl.loops.actor_critic import learner_state
    from tdrl.nets import deterministic_actor

    return learner_state, deterministic_actor, SquashedGaussianActor


def _dqn_parts() -> Any:
    """(Config, build_q_network, Spaces) of DQN."""
    from tdrl.algos.dqn import Config, build_q_network
    from tdrl.envs.spaces import Spaces

    return Config, build_q_network, Spaces


def _onpolicy_parts() -> Any:
    """(Spaces, make_policy, rms_from_state) of VPG / PPO."""
    from tdrl.envs.spaces import Spaces
    from tdrl.loops.onpolicy import rms_from_state
    from tdrl.onpolicy import make_policy

    return Spaces, make_policy, rms_from_state


# ---- pre- and post-processing as modules, so they are part of the graph ------------------


class RescaleAction(nn.Module):
    """a ∈ [-1, 1]^|A| → a_Low + (a + 1)/2 (a_High − a_Low), the env's bounds."""

    def __init__(self, low: Any, high: Any):
        super().__init__()
        self.register_buffer("low", torch.as_tensor(np.asarray(low, np.float32)))
        self.register_buffer("high", torch.as_tensor(np.asarray(high, np.float32)))

    def forward(self, act: torch.Tensor) -> torch.Tensor:
        return self.low + 0.5 * (act + 1.0) * (self.high - self.low)


class NormalizeObs(nn.Module):
    """(s − mean) / sqrt(var + 1e-8), clipped to ±clip: the frozen running normaliser."""

    def __init__(self, mean: Any, var: Any, clip: float = 10.0):
        super().__init__()
        self.register_buffer("mean", torch.as_tensor(np.asarray(mean, np.float32)))
        # the square root in float64, as the NumPy normaliser computes it
        std = np.sqrt(np.asarray(var, np.float64) + 1e-8).astype(np.float32)
        self.register_buffer("std", torch.as_tensor(std))
        self.clip = float(clip)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return ((obs - self.mean) / self.std).clamp(-self.clip, self.clip)


class _Call(nn.Module):
    """`fn(obs)` of a module's method (SAC's mean_action, a policy's mode) as a forward."""

    def __init__(self, module: nn.Module, method: str):
        super().__init__()
        self.module, self.method = module, method

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return getattr(self.module, self.method)(obs)


class ExportedPolicy(nn.Module):
    """obs batch → env action batch: flatten, normalise, network, then argmax / rescale / clip."""

    def __init__(self, net: nn.Module, *, flatten: bool = True, normalize: nn.Module | None = None,
                 rescale: RescaleAction | None = None, argmax: bool = False,
                 clip: tuple[Any, Any] | None = None):
        super().__init__()
        self.net, self.flatten, self.argmax = net, flatten, argmax
        self.normalize = normalize if normalize is not None else nn.Identity()
        self.rescale = rescale if rescale is not None else nn.Identity()
        self.clip = clip is not None
        if clip is not None:
            self.register_buffer("low", torch.as_tensor(np.asarray(clip[0], np.float32)))
            self.register_buffer("high", torch.as_tensor(np.asarray(clip[1], np.float32)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.flatten(1).float() if self.flatten else obs
        out = self.net(self.normalize(x))
        if self.argmax:
            return out.argmax(-1)
        out = self.rescale(out)
        return torch.minimum(torch.maximum(out, self.low), self.high) if self.clip else out


# ---- one builder per algorithm --------------------------------------------------------------


def _actor_critic(payload: dict[str, Any]) -> tuple[nn.Module, Any]:
    learner_state, deterministic_actor, squashed_gaussian_actor = _actor_critic_parts()
    cfg = payload["config"]
    state, spaces = learner_state(payload)
    hidden = tuple(cfg["actor_hidden"])
    if payload["algo"] == "sac":
        actor = squashed_gaussian_actor(spaces.obs_dim, spaces.act_dim, hidden, spaces.obs_keys)
        actor.load_state_dict(state["actor"])
        net: nn.Module = _Call(actor, "mean_action")  # tanh(μ_θ(s))
    else:
        net = deterministic_actor(spaces.obs_dim, spaces.act_dim, hidden, spaces.obs_keys)
        net.load_state_dict(state["actor"])
    return ExportedPolicy(net, rescale=RescaleAction(spaces.act_low, spaces.act_high)), spaces


def _dqn(payload: dict[str, Any]) -> tuple[nn.Module, Any]:
    from tdrl.config import from_dict

    config_cls, build_q_network, spaces_cls = _dqn_parts()
    cfg = from_dict(config_cls, payload["config"], source="checkpoint config")
    state = payload["state"].get("agent", payload["state"])  # step_*.pt or best.pt
    spaces = spaces_cls.from_state(state["spaces"])
    q_net = build_q_network(cfg, spaces.obs_shape, spaces.act_dim, spaces.obs_keys)
    q_net.load_state_dict(state["q_net"])
    # Atari stacks are uint8 frames (the network scales them by 1/255 itself)
    return ExportedPolicy(q_net, flatten=False, argmax=True), spaces  # a = argmax_a Q_φ(s, a)


def _onpolicy(payload: dict[str, Any]) -> tuple[nn.Module, Any]:
    spaces_cls, make_policy, rms_from_state = _onpolicy_parts()
    cfg, s = payload["config"], payload["state"]
    spaces = spaces_cls.from_state(s["spaces"])
    policy = make_policy(spaces, tuple(cfg["hidden"]), cfg["activation"], cfg["log_std_init"],
                         ortho_init=False)
    policy.load_state_dict(s["agent"]["policy"])
    rms = rms_from_state(s["collector"]["obs_rms"])
    normalize = NormalizeObs(rms.mean, rms.var) if rms is not None else None
    model = ExportedPolicy(_Call(policy, "mode"), normalize=normalize,
                           flatten=len(spaces.obs_shape) != 3,  # the CNN takes (C, H, W) frames
                           clip=None if spaces.discrete else (spaces.act_low, spaces.act_high))
    return model, spaces


BUILDERS: dict[str, Callable[[dict[str, Any]], tuple[nn.Module, Any]]] = {
    "dqn": _dqn, "ddpg": _actor_critic, "td3": _actor_critic, "sac": _actor_critic,
    "vpg": _onpolicy, "ppo": _onpolicy,
}
NOT_EXPORTABLE = {
    "ga_ddpg": "its actor reads a point cloud and a goal (a dict of arrays), not one observation "
               "tensor; run it with `tdrl eval` or tdrl.load",
    "q_iteration": "it is a Q-table, not a network: the greedy action is q_table.npy's argmax",
    "q_learning": "it is a Q-table, not a network: the greedy action is q_table.npy's argmax",
}


@contextlib.contextmanager
def _float32_products() -> Iterator[None]:
    """Products in full float32 while tracing, whatever precision a training run left set."""
    matmul = torch.backends.mkldnn.matmul
    saved = matmul.fp32_precision
    matmul.fp32_precision = "ieee"
    try:
        yield
    finally:
        matmul.fp32_precision = saved


class PackKeys(nn.Module):
    """One tensor per Dict key (the layout's order) → the packed vector → the policy."""

    def __init__(self, layout: tuple[Any, ...], policy: nn.Module):
        super().__init__()
        self.layout, self.policy = layout, policy
        for i, key in enumerate(layout):  # index → one-hot by comparison with start..start+n−1
            if key.kind == "onehot":
                self.register_buffer(f"values_{i}", torch.arange(key.size) + key.start)

    def forward(self, *keys: torch.Tensor) -> torch.Tensor:
        parts = []
        for i, (key, x) in enumerate(zip(self.layout, keys, strict=True)):
            if key.kind == "onehot":
                parts.append((x.reshape(-1, 1).long() == getattr(self, f"values_{i}")).float())
            else:
                parts.append(x.reshape(x.shape[0], -1).float())
        return self.policy(torch.cat(parts, dim=1))


def example_inputs(spaces: Any) -> tuple[tuple[torch.Tensor, ...], list[str]]:
    """A batch of 2 zero observations per graph input, and the inputs' names."""
    if spaces.obs_keys:
        dtypes = {"image": torch.uint8, "onehot": torch.int64, "vector": torch.float32}
        return (tuple(torch.zeros((2, *key.shape), dtype=dtypes[key.kind])
                      for key in spaces.obs_keys), [key.name for key in spaces.obs_keys])
    dtype = torch.uint8 if spaces.obs_dtype == "uint8" else torch.float32
    return (torch.zeros((2, *spaces.obs_shape), dtype=dtype),), ["obs"]


def policy_module(payload: dict[str, Any]) -> tuple[nn.Module, tuple[torch.Tensor, ...], list[str]]:
    """(module: obs batch → env action batch, example inputs, input names) for a checkpoint."""
    algo = payload["algo"]
    if algo in NOT_EXPORTABLE:
        raise UserError(f"{algo} cannot be exported: {NOT_EXPORTABLE[algo]}")
    if algo not in BUILDERS:
        raise UserError(f"no exporter for algorithm '{algo}'; exportable: {', '.join(BUILDERS)}")
    model, spaces = BUILDERS[algo](payload)
    if spaces.obs_keys:
        model = PackKeys(spaces.obs_keys, model)
    inputs, names = example_inputs(spaces)
    return model.eval().requires_grad_(False), inputs, names


def export_policy(path: str | Path, out: str | Path, fmt: Format = "onnx",
                  checkpoint_file: str | Path | None = None) -> Path:
    """Write the deterministic policy of a run dir (latest checkpoint) or checkpoint file."""
    from tdrl.api import find_checkpoint

    if fmt not in FORMATS:
        raise UserError(f"unknown export format '{fmt}'; choose one of: {', '.join(FORMATS)}")
    model, inputs, names = policy_module(checkpoint.load(find_checkpoint(path, checkpoint_file)))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with _float32_products(), torch.no_grad():
        if fmt == "torchscript":
            _torchscript(model, inputs, out)
        else:
            _onnx(model, inputs, names, out)
    return out


def _torchscript(model: nn.Module, inputs: tuple[torch.Tensor, ...], out: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.jit's deprecation notice is not the user's to fix
        traced = torch.jit.trace(model, inputs, check_trace=False)
    traced.save(str(out))


def _batch_axes(model: nn.Module, n: int, batch: Any) -> tuple[Any, ...]:
    """Axis 0 of every input is the batch; PackKeys takes its inputs as one *keys argument."""
    axes = tuple({0: batch} for _ in range(n))
    return (axes,) if isinstance(model, PackKeys) else axes


def _onnx(model: nn.Module, inputs: tuple[torch.Tensor, ...], names: list[str], out: Path) -> None:
    for name in ("onnx", "onnxscript"):  # the torch.export-based exporter writes through both
        try:
            __import__(name)
        except ModuleNotFoundError as e:
            raise UserError(f"ONNX export needs the export extra (missing '{e.name}'); run: "
                            f"pip install 'tdrl[export]'") from e
    batch = torch.export.Dim("batch", min=1)
    # the exporter logs, e.g., that torchvision's operators are skipped: nothing a user acts on
    onnx_logger = logging.getLogger("torch.onnx")
    level = onnx_logger.level
    onnx_logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            program = torch.onnx.export(model, inputs, input_names=names,
                                        output_names=["action"],
                                        dynamic_shapes=_batch_axes(model, len(inputs), batch),
                                        dynamo=True, verbose=False, report=False)
    finally:
        onnx_logger.setLevel(level)
    program.save(str(out))
