"""Demonstration datasets: expert roll-outs written as a NumPy `.npz` (no pickles).

    tdrl grasp collect --episodes 300 --split train --noise 0.1 --out demos.npz

One row per env step, in episode order, with the arrays of `tdrl.grasp_data.GraspReplay`:

| key | shape, dtype | meaning |
|---|---|---|
| `points`, `next_points` | (S, N, 3) float16 | object cloud in the EE frame at s_t and s_{t+1} |
| `time_left`, `next_time_left` | (S, 1) float32 | (T − t)/T at s_t and s_{t+1} |
| `act` | (S, 6) float32 | executed action in [−1, 1] (DART-perturbed when `noise > 0`) |
| `expert_act`, `has_expert` | (S, 6), (S,) | the clean expert label a*_t (DAgger / BC target) |
| `goal`, `has_goal` | (S, 4, 4), (S,) | goal grasp relative to the EE at s_t, g*_t = T_t⁻¹ T_grasp |
| `rew`, `terminated` | (S,) float32 | sparse reward (1 iff lifted) and episode end |
| `episode_start`, `episode_length`, `episode_seed`, `episode_success` | (E,) | per episode |
| `format` | () str | `tdrl-grasp-demos-v1` |

`load_demonstrations(path)` reads it back with `allow_pickle=False`; GA-DDPG's `--dataset`
accepts such a file.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from tdrl.checkpoint import umask_mode
from tdrl.errors import UserError

FORMAT = "tdrl-grasp-demos-v1"
STEP_KEYS = ("points", "next_points", "time_left", "next_time_left", "act", "rew", "terminated",
             "expert_act", "has_expert", "goal", "has_goal")


def collect_demonstrations(episodes: int, split: str = "train", seed: int = 0, noise: float = 0.0,
                           num_points: int = 1024, gripper_points: bool = False,
                           progress: bool = True) -> dict[str, np.ndarray]:
    """Roll out the expert `episodes` times (episode i: reset(seed=seed + i)) and stack the steps."""
    from tdrl.envs.grasp.env import PandaGraspEnv  # imports pybullet: only when used
    from tdrl.envs.grasp.expert import DartNoise, GraspExpert
    from tdrl.grasp_data import GraspReplay, rollout
    from tdrl.logger import Progress

    env = PandaGraspEnv(split=split, num_points=num_points, include_gripper_points=gripper_points)
    expert, dart = GraspExpert(env), DartNoise(sigma=noise)
    rng = np.random.default_rng(seed)
    replay = GraspReplay(episodes * (env.config.horizon + 1), num_points, gripper_points, seed)
    starts, lengths, successes = [], [], []
    bar = Progress(episodes, f"collect {split}", enabled=progress)
    for i in range(episodes):
        starts.append(len(replay))
        ep = rollout(env, expert, seed + i, rng, None, dart, label=True, hindsight=False)
        replay.add_episode(ep)
        lengths.append(len(ep))
        successes.append(ep.success)
        bar.update(i + 1, success=float(np.mean(successes)))
    bar.close()
    env.close()
    state = replay.state_dict()
    data = {k: state[k].numpy() for k in STEP_KEYS}
    data |= {"episode_start": np.asarray(starts, np.int64),
             "episode_length": np.asarray(lengths, np.int64),
             "episode_seed": seed + np.arange(episodes, dtype=np.int64),
             "episode_success": np.asarray(successes, bool), "format": np.asarray(FORMAT)}
    return data


def save_demonstrations(path: Path, data: dict[str, np.ndarray]) -> Path:
    """Write atomically: a temp file in the same folder, then a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp.npz", dir=path.parent)
    os.close(fd)
    try:
        os.chmod(tmp, umask_mode())
        np.savez_compressed(tmp, **data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_demonstrations(path: Path) -> dict[str, np.ndarray]:
    """Read a dataset written by `tdrl grasp collect`; refuse anything else with a clear error."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"demonstration file '{path}' does not exist; write one with "
                        f"`tdrl grasp collect --out {path}`")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (ValueError, OSError, EOFError) as e:
        raise UserError(f"'{path}' is not a readable .npz demonstration file ({e})") from e
    if str(data.get("format", "")) != FORMAT or any(k not in data for k in STEP_KEYS):
        raise UserError(f"'{path}' is not a {FORMAT} file; write one with `tdrl grasp collect`")
    return data


def as_replay_state(data: dict[str, np.ndarray], seed: int = 0) -> dict[str, Any]:
    """The `GraspReplay.load_state_dict` form of a loaded dataset."""
    import torch

    size = len(data["rew"])
    return {**{k: torch.from_numpy(np.asarray(data[k])) for k in STEP_KEYS}, "pos": size,
            "size": size, "generator": torch.Generator().manual_seed(seed).get_state()}
