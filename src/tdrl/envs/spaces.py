"""What the networks need to know about an env's spaces, checked once for every algorithm.

`check_spaces` turns Gymnasium spaces into one `Spaces` record or a one-line UserError naming
the way out; checkpoints store `Spaces.as_state()`, so a policy is rebuilt without the env.

Actions. Continuous actors work in the normalised box [-1, 1]^|A|; `Spaces.to_env` maps it
affinely onto the env's [a_Low, a_High]. Replay buffers store normalised actions, so the
lecture's "clip(·, a_Low, a_High)" is `clamp(·, -1, 1)` and noise scales are in units of half
the action range (TD3's `σ · max_action`).

Dict observations reach the networks packed into one vector (`tdrl.envs.dict_obs`);
`Spaces.obs_keys` keeps where each key sits, so a network can send image keys through a CNN.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from tdrl.envs.dict_obs import ObsKey, PackedDictBox
from tdrl.errors import UserError


@dataclass(frozen=True)
class Spaces:
    """Observation shape and dtype; Discrete action count or the Box action bounds; the keys of
    a packed Dict observation."""

    obs_shape: tuple[int, ...]
    obs_dtype: str = "float32"
    n_actions: int | None = None  # Discrete actions
    act_low: tuple[float, ...] = ()  # Box actions (flattened)
    act_high: tuple[float, ...] = ()
    obs_keys: tuple[ObsKey, ...] = ()  # Dict observations: the packed layout

    @property
    def image_keys(self) -> tuple[ObsKey, ...]:
        return tuple(key for key in self.obs_keys if key.kind == "image")

    @property
    def discrete(self) -> bool:
        return self.n_actions is not None

    @property
    def obs_dim(self) -> int:
        return int(np.prod(self.obs_shape))

    @property
    def act_dim(self) -> int:
        """Number of actions (Discrete) or of action dimensions (Box)."""
        return self.n_actions if self.n_actions is not None else len(self.act_low)

    def to_env(self, act: np.ndarray) -> np.ndarray:
        """Normalised a ∈ [-1, 1] → env action a_Low + (a + 1)/2 (a_High − a_Low)."""
        low, high = np.asarray(self.act_low), np.asarray(self.act_high)
        return (low + 0.5 * (act + 1.0) * (high - low)).astype(np.float32)

    def clip(self, act: np.ndarray) -> np.ndarray:
        """An unsquashed Box action clipped into [a_Low, a_High] (Discrete: unchanged)."""
        if self.discrete:
            return act
        low, high = np.asarray(self.act_low, np.float32), np.asarray(self.act_high, np.float32)
        return np.minimum(np.maximum(act, low), high)

    def as_state(self) -> dict[str, Any]:
        return {"obs_shape": list(self.obs_shape), "obs_dtype": self.obs_dtype,
                "n_actions": self.n_actions, "act_low": list(self.act_low),
                "act_high": list(self.act_high),
                "obs_keys": [key.as_state() for key in self.obs_keys]}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Spaces:
        n = state.get("n_actions")
        return cls(tuple(int(d) for d in state["obs_shape"]), str(state["obs_dtype"]),
                   None if n is None else int(n), tuple(map(float, state["act_low"])),
                   tuple(map(float, state["act_high"])),
                   tuple(ObsKey.from_state(k) for k in state.get("obs_keys", ())))


def check_spaces(obs_space: gym.Space, act_space: gym.Space, algo: str, env_id: str,
                 actions: Literal["box", "discrete", "either"],
                 observations: Literal["vector", "any"] = "vector") -> Spaces:
    """The env's spaces as `Spaces`, or a UserError that says which algorithm or wrapper fits.
    A packed Dict observation (`PackedDictBox`) is a vector for every algorithm, its `obs_keys`
    telling the networks which parts are images."""
    if actions == "box" and not isinstance(act_space, gym.spaces.Box):
        raise UserError(f"{algo} needs a continuous (Box) action space; '{env_id}' has "
                        f"{act_space}: use dqn instead")
    if actions == "discrete" and not isinstance(act_space, gym.spaces.Discrete):
        raise UserError(f"{algo} needs Discrete actions; '{env_id}' has {act_space}: use sac or td3")
    if not isinstance(act_space, (gym.spaces.Box, gym.spaces.Discrete)) or (
            isinstance(act_space, gym.spaces.Box) and len(act_space.shape) != 1):
        raise UserError(f"'{env_id}' has action space {act_space}; {algo} supports Discrete and "
                        f"flat Box actions: use dqn or sac for others")
    if not isinstance(obs_space, gym.spaces.Box):
        kind = "flat Box" if observations == "vector" else "Box"
        raise UserError(f"{algo} needs {kind} observations; '{env_id}' has {obs_space}: flatten "
                        f"them with gymnasium.wrappers.FlattenObservation")
    if observations == "vector" and len(obs_space.shape) != 1:
        raise UserError(f"{algo} needs flat Box (vector) observations; '{env_id}' has "
                        f"{obs_space}: flatten them with gymnasium.wrappers.FlattenObservation "
                        f"or use dqn for images")
    keys: tuple[ObsKey, ...] = getattr(obs_space, "layout", ()) if isinstance(
        obs_space, PackedDictBox) else ()
    obs = (tuple(int(d) for d in obs_space.shape), str(np.dtype(obs_space.dtype)))
    if isinstance(act_space, gym.spaces.Discrete):
        return Spaces(*obs, n_actions=int(act_space.n), obs_keys=keys)
    if actions == "box" and not (np.all(np.isfinite(act_space.low))
                                 and np.all(np.isfinite(act_space.high))):
        raise UserError(f"{algo} squashes actions into the env's bounds, but '{env_id}' has "
                        f"unbounded actions {act_space}; wrap it with "
                        f"gymnasium.wrappers.ClipAction or give it finite bounds")
    return Spaces(*obs, act_low=tuple(map(float, act_space.low.ravel())),
                  act_high=tuple(map(float, act_space.high.ravel())), obs_keys=keys)
