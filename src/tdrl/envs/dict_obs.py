"""Dict observations as one flat vector that remembers its keys.

Every deep algorithm in tdrl stores and batches observations as arrays, so an env whose
observation space is a `gymnasium.spaces.Dict` is wrapped (by `tdrl.envs.make_env` and
`make_vec_env`) in `PackDictObservation`: each step's dict becomes one float32 vector, the keys
in the space's order, each key's values flattened. The wrapper's observation space is a
`PackedDictBox`, a Box that also carries the layout (`ObsKey` per key), so the networks can cut
the vector back into its keys: vector keys are used as they are, image keys go through a CNN
(`tdrl.encoders.DictEncoder`).

What each sub-space becomes:
- `Box` of 3 dimensions and dtype uint8: an image, (C, H, W) or (H, W, C) (channels last when
  the last dimension is ≤ 4 and the first is not), pixel values 0–255;
- any other `Box`: its values, flattened;
- `Discrete(n)`: a one-hot vector of n;
- `MultiBinary`: its 0/1 values, flattened.
Nested Dicts, Tuples and other spaces are refused with one line naming the way out.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from tdrl.errors import UserError

Kind = Literal["vector", "onehot", "image"]


@dataclass(frozen=True)
class ObsKey:
    """One key of a Dict observation and where it sits in the packed vector."""

    name: str
    shape: tuple[int, ...]  # the key's own shape (an image's as the env gives it)
    kind: Kind
    size: int  # its width in the packed vector (onehot: n)
    start: int = 0  # Discrete(n, start): the value that maps to index 0

    @property
    def channels_last(self) -> bool:
        return self.kind == "image" and self.shape[-1] <= 4 < self.shape[0]

    @property
    def image_shape(self) -> tuple[int, int, int]:
        """(C, H, W), the order convolutions take."""
        c, h, w = (self.shape[2], self.shape[0], self.shape[1]) if self.channels_last \
            else self.shape
        return int(c), int(h), int(w)

    def as_state(self) -> dict[str, Any]:
        return {"name": self.name, "shape": list(self.shape), "kind": self.kind,
                "size": self.size, "start": self.start}

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> ObsKey:
        return cls(str(state["name"]), tuple(int(d) for d in state["shape"]),
                   state["kind"], int(state["size"]), int(state.get("start", 0)))


Layout = tuple[ObsKey, ...]


def obs_layout(space: gym.spaces.Dict) -> Layout:
    """The packed layout of a Dict space, or a UserError naming the key that cannot be packed."""
    keys = []
    for name, sub in space.spaces.items():
        if isinstance(sub, gym.spaces.Box):
            image = len(sub.shape) == 3 and sub.dtype == np.uint8
            keys.append(ObsKey(str(name), tuple(int(d) for d in sub.shape),
                               "image" if image else "vector", int(np.prod(sub.shape))))
        elif isinstance(sub, gym.spaces.Discrete):
            keys.append(ObsKey(str(name), (), "onehot", int(sub.n), int(sub.start)))
        elif isinstance(sub, gym.spaces.MultiBinary):
            shape = tuple(int(d) for d in np.atleast_1d(sub.shape))
            keys.append(ObsKey(str(name), shape, "vector", int(np.prod(shape))))
        else:
            raise UserError(f"observation key '{name}' is {sub}; tdrl packs Box, Discrete and "
                            f"MultiBinary keys of a Dict: flatten it with a gymnasium "
                            f"ObservationWrapper first")
    if not keys:
        raise UserError("the env's Dict observation space has no keys")
    return tuple(keys)


def layout_bounds(space: gym.spaces.Dict, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Element-wise low and high of the packed vector."""
    lows, highs = [], []
    for key in layout:
        sub = space.spaces[key.name]
        if key.kind == "onehot" or isinstance(sub, gym.spaces.MultiBinary):
            lows.append(np.zeros(key.size))
            highs.append(np.ones(key.size))
        else:
            lows.append(np.asarray(sub.low, np.float64).ravel())
            highs.append(np.asarray(sub.high, np.float64).ravel())
    return (np.concatenate(lows).astype(np.float32), np.concatenate(highs).astype(np.float32))


def packed_size(layout: Layout) -> int:
    return sum(key.size for key in layout)


def is_batch(layout: Layout, obs: Mapping[str, Any]) -> bool:
    """Whether a dict holds one observation or a batch (a leading dimension on every key)."""
    key = layout[0]
    value = np.asarray(obs[key.name])
    return value.ndim == len(key.shape) + 1


def pack(layout: Layout, obs: Mapping[str, Any]) -> np.ndarray:
    """One observation dict → (n,) float32, or a batch of them (each key (B, ...)) → (B, n)."""
    missing = [key.name for key in layout if key.name not in obs]
    if missing:
        raise UserError(f"observation dict lacks the key(s) {', '.join(missing)}; it needs "
                        f"{', '.join(key.name for key in layout)}")
    batch = is_batch(layout, obs)
    n = len(np.asarray(obs[layout[0].name])) if batch else 1
    out = np.zeros((n, packed_size(layout)), np.float32)
    offset = 0
    for key in layout:
        value = np.asarray(obs[key.name])
        if key.kind == "onehot":
            index = value.reshape(n).astype(np.int64) - key.start
            if np.any((index < 0) | (index >= key.size)):
                raise UserError(f"observation key '{key.name}' = {value.tolist()} lies outside "
                                f"Discrete({key.size}, start={key.start})")
            out[np.arange(n), offset + index] = 1.0
        else:
            if value.size != n * key.size:
                raise UserError(f"observation key '{key.name}' has shape {value.shape}; the "
                                f"policy expects {key.shape} (or a batch of them)")
            out[:, offset:offset + key.size] = value.reshape(n, key.size)
        offset += key.size
    return out if batch else out[0]


class PackedDictBox(gym.spaces.Box):
    """The packed vector's Box, with the Dict layout it came from (`layout`)."""

    layout: Layout = ()

    @classmethod
    def of(cls, space: gym.spaces.Dict) -> PackedDictBox:
        layout = obs_layout(space)
        low, high = layout_bounds(space, layout)
        box = cls(low, high, dtype=np.float32)
        box.layout = layout
        return box


class PackDictObservation(gym.ObservationWrapper):
    """Dict observations → one float32 vector (`pack`); the space keeps the layout."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = PackedDictBox.of(env.observation_space)
        self.layout = self.observation_space.layout

    def observation(self, observation: Any) -> np.ndarray:
        return pack(self.layout, observation)


def pack_dict_observations(env: gym.Env) -> gym.Env:
    """`env` wrapped in PackDictObservation if it has Dict observations, else `env` itself."""
    if isinstance(env.observation_space, gym.spaces.Dict):
        return PackDictObservation(env)
    return env
