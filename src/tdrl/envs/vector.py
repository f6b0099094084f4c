"""Vectorised environments for collection, with the autoreset mode chosen explicitly.

Gymnasium ≥ 1.0 defaults to NEXT_STEP autoreset: after an episode ends, the *next* `step()`
resets that sub-env, ignores its action and returns reward 0 — a fake transition that must never
reach a replay buffer. tdrl uses SAME_STEP instead: the step that ends an episode already returns
the reset observation, and the true final observation comes in `info["final_obs"]`.
`real_next_obs` puts it back, so s' is always the state the action actually led to.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from tdrl.envs import bad_kwarg_message, gym_target
from tdrl.envs.dict_obs import pack_dict_observations
from tdrl.errors import UserError


def make_vec_env(env_id: str, num_envs: int, env_kwargs: dict[str, Any] | None = None,
                 wrappers: list[Callable[[gym.Env], gym.Env]] | None = None,
                 asynchronous: bool = False) -> gym.vector.VectorEnv:
    """`num_envs` copies of `env_id` with SAME_STEP autoreset and episode statistics."""
    target, kwargs = gym_target(env_id, env_kwargs or {})  # an id, or a spec for module:Class
    # last, after the caller's wrappers: a Dict observation becomes one vector that keeps its keys
    wrappers = [*(wrappers or []), pack_dict_observations]
    try:
        envs = gym.make_vec(
            target, num_envs=num_envs, vectorization_mode="async" if asynchronous else "sync",
            vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
            wrappers=wrappers, **kwargs)
    except ModuleNotFoundError as e:
        raise UserError(f"env '{env_id}' needs the missing package '{e.name}'; pip install it") from e
    except (gym.error.Error, TypeError, ValueError) as e:
        raise UserError(f"cannot make env '{env_id}' with {env_kwargs or 'no kwargs'}: {e}") from e
    except KeyError as e:  # the env looked a kwarg's value up in its own table (map_name=9x9)
        raise UserError(bad_kwarg_message(env_id, kwargs, e)) from e
    return gym.wrappers.vector.RecordEpisodeStatistics(envs)


def real_next_obs(next_obs: np.ndarray, infos: dict[str, Any]) -> np.ndarray:
    """s' for every sub-env: the final observation where an episode just ended."""
    if "_final_obs" not in infos or not np.any(infos["_final_obs"]):
        return next_obs
    real = np.array(next_obs, copy=True)
    for i in np.flatnonzero(infos["_final_obs"]):
        real[i] = infos["final_obs"][i]
    return real


def finished_episodes(infos: dict[str, Any]) -> list[tuple[float, int]]:
    """(return, length) of the episodes that ended this step (RecordEpisodeStatistics)."""
    if "_episode" not in infos:
        return []
    mask = infos["_episode"]
    return [(float(infos["episode"]["r"][i]), int(infos["episode"]["l"][i]))
            for i in np.flatnonzero(mask)]


def game_continues(infos: dict[str, Any], i: int = 0) -> bool:
    """Whether sub-env i's episode that just ended was a lost life of a game that goes on
    (`tdrl.atari.EpisodicLife`): its autoreset continued the game, which no seeded reset may
    restart."""
    final = infos.get("final_info", {})
    return bool("_life_lost" in final and final["_life_lost"][i] and final["life_lost"][i])
