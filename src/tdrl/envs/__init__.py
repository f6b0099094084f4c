"""tdrl's own environments and the one place that turns an env id into an env.

Importing `tdrl` registers:
- `tdrl/GridWorld-v0`: the lecture's 12×7 grid world (see `tdrl.envs.gridworld`);
- `tdrl/PandaGrasp-v0`: 6D grasping from point clouds (needs the `grasp` extra: pybullet).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from tdrl.errors import UserError
from tdrl.utils import did_you_mean

GRIDWORLD_ID = "tdrl/GridWorld-v0"
GRASP_ID = "tdrl/PandaGrasp-v0"


def register_envs() -> None:
    if GRIDWORLD_ID not in gym.registry:
        gym.register(GRIDWORLD_ID, entry_point="tdrl.envs.gridworld:GridWorld",
                     max_episode_steps=200)
    if GRASP_ID not in gym.registry:
        gym.register(GRASP_ID, entry_point="tdrl.envs.grasp.env:PandaGraspEnv")


def tdrl_env_ids() -> list[str]:
    return sorted(k for k in gym.registry if k.startswith("tdrl/"))


def _import_env_plugins(env_id: str) -> None:
    """Registering Atari or MuJoCo ids needs their packages imported first."""
    if env_id.startswith("ALE/"):
        try:
            import ale_py

            gym.register_envs(ale_py)
        except ImportError as e:
            raise UserError(
                f"env '{env_id}' needs the Atari extra; run: pip install 'tdrl[atari]'") from e


def check_env_id(env_id: str) -> None:
    """Raise a one-line UserError for an id Gymnasium does not know."""
    _import_env_plugins(env_id)
    if env_id not in gym.registry:
        raise UserError(
            f"unknown env id '{env_id}'{did_you_mean(env_id, gym.registry)}; "
            f"`tdrl list` shows tdrl's envs, gymnasium.pprint_registry() all of them"
        )


def make_env(env_id: str, render_mode: str | None = None, **kwargs: Any) -> gym.Env:
    """`gymnasium.make` with user-facing errors for unknown ids and missing extras."""
    check_env_id(env_id)
    try:
        return gym.make(env_id, render_mode=render_mode, **kwargs)
    except ModuleNotFoundError as e:
        extra = {"pybullet": "grasp", "mujoco": "mujoco", "ale_py": "atari"}.get(
            (e.name or "").split(".")[0])
        hint = f"pip install 'tdrl[{extra}]'" if extra else f"pip install {e.name}"
        raise UserError(f"env '{env_id}' needs the missing package '{e.name}'; run: {hint}") from e
    except (gym.error.Error, TypeError, ValueError) as e:
        raise UserError(f"cannot make env '{env_id}' with {kwargs or 'no kwargs'}: {e}") from e


register_envs()
