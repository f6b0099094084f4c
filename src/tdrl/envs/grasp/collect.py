"""Demonstration datasets: expert roll-outs written as a NumPy `.npz` (no pickles).

    tdrl grasp collect --episodes 300 --split train --noise 0.1 --out demos.npz

One row per env step, in episode order, with the arrays of `tdrl.replay.grasp.GraspReplay`:

| key | shape, dtype | meaning |
|---|---|---|
| `points`, `next_points` | (S, N, 3) float16 | object cloud in the EE frame at s_t, s_{t+1} (4: point_age) |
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
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tdrl.checkpoint import umask_mode
from tdrl.errors import UserError

if TYPE_CHECKING:
    from tdrl.envs.grasp.expert import ExpertConfig

FORMAT = "tdrl-grasp-demos-v1"
STEP_KEYS = ("points", "next_points", "time_left", "next_time_left", "act", "rew", "terminated",
             "expert_act", "has_expert", "goal", "has_goal")


def collect_demonstrations(episodes: int, split: str = "train", seed: int = 0, noise: float = 0.0,
                           num_points: int = 1024, gripper_points: bool = False,
                           progress: bool = True, workers: int = 1,
                           env_kwargs: dict[str, Any] | None = None,
                           expert: ExpertConfig | None = None) -> dict[str, np.ndarray]:
    """Roll out the expert `episodes` times (episode i: reset(seed=seed + i)) and stack the steps.

    The env is ``PandaGraspEnv(split=split, num_points=..., include_gripper_points=...,
    **env_kwargs)`` (e.g. ``{"motion": "handover"}``, ``{"objects": PATH}``; keys there override
    the two arguments) and the expert ``GraspExpert(env, expert)`` (e.g. ``ExpertConfig(
    replan="never")``, the default expert if None). Episode i runs in a fresh env reset with
    seed + i and draws its DART noise from its own generator seeded by (seed, i), so
    `workers > 1` (Ray actors) returns exactly the dataset that one process would.
    """
    from tdrl.envs.grasp.env import GraspConfig  # imports pybullet: only when used
    from tdrl.logger import Progress
    from tdrl.replay.grasp import GraspReplay

    kwargs = {"num_points": num_points, "include_gripper_points": gripper_points,
              **(env_kwargs or {})}
    if "split" in kwargs:
        raise ValueError("pass the split as `split`, not in env_kwargs")
    env_cfg = GraspConfig(split=split, **kwargs)  # fails here, not in a Ray actor
    replay = GraspReplay(episodes * (env_cfg.horizon + 1), env_cfg.num_points,
                         env_cfg.include_gripper_points, seed,
                         point_dim=4 if env_cfg.point_age else 3)
    starts, lengths, successes = [], [], []
    bar = Progress(episodes, f"collect {env_cfg.objects or split}", enabled=progress)
    runner = EpisodeRunner(split, seed, noise, kwargs, expert)
    for ep in _episodes(runner, episodes, workers):
        starts.append(len(replay))
        replay.add_episode(ep)
        lengths.append(len(ep))
        successes.append(ep.success)
        bar.update(len(lengths), success=float(np.mean(successes)))
    bar.close()
    return dataset_arrays(replay, starts, lengths, successes, seed)


def dataset_arrays(replay: Any, starts: list[int], lengths: list[int], successes: list[bool],
                   seed: int) -> dict[str, np.ndarray]:
    """A dataset file's arrays: every stored step of `replay`, plus where each episode starts,
    its length, seed (seed + i) and success."""
    state = replay.state_dict()
    data = {k: state[k].numpy() for k in STEP_KEYS}
    data |= {"episode_start": np.asarray(starts, np.int64),
             "episode_length": np.asarray(lengths, np.int64),
             "episode_seed": seed + np.arange(len(lengths), dtype=np.int64),
             "episode_success": np.asarray(successes, bool), "format": np.asarray(FORMAT)}
    return data


class EpisodeRunner:
    """Rolls out expert episodes by index: in this process, or as a Ray actor.

    Each episode gets a fresh env. One env reused for many episodes is not a function of the
    reset seed alone: after some twenty episodes in one pybullet world, the observation after
    the final lift differs in the 4th decimal from that of a fresh world (bodies accumulate;
    found by comparing serial and parallel datasets). A fresh env costs about 0.3 s.
    """

    def __init__(self, split: str, seed: int, noise: float, env_kwargs: dict[str, Any],
                 expert: ExpertConfig | None = None) -> None:
        self.split, self.seed, self.noise = split, seed, noise
        self.env_kwargs, self.expert = dict(env_kwargs), expert

    def episode(self, i: int) -> Any:
        from tdrl.envs.grasp.env import PandaGraspEnv  # imports pybullet: only when used
        from tdrl.envs.grasp.expert import DartNoise, GraspExpert
        from tdrl.grasp_data import rollout

        env = PandaGraspEnv(split=self.split, **self.env_kwargs)
        try:
            rng = np.random.default_rng([self.seed, i])  # per episode: the same noise anywhere
            return rollout(env, GraspExpert(env, self.expert), self.seed + i, rng, None,
                           DartNoise(sigma=self.noise), label=True, hindsight=False)
        finally:
            env.close()

    def run(self, indices: list[int]) -> list[Any]:
        return [self.episode(i) for i in indices]


def _episodes(runner: EpisodeRunner, episodes: int, workers: int) -> Iterator[Any]:
    """Episodes 0..episodes-1 in order: in this process, or in chunks on `workers` Ray actors
    (each a copy of `runner`)."""
    if workers <= 1:
        yield from (runner.episode(i) for i in range(episodes))
        return
    try:
        import ray
        from ray.util import ActorPool
    except ModuleNotFoundError as e:
        raise UserError("--workers > 1 runs episodes on Ray; install it with "
                        "pip install 'tdrl[sweep]' or pass --workers 1") from e
    started = not ray.is_initialized()
    if started:
        # a Ray of our own, not whatever cluster `ray start` last left running on the host
        ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        args = (runner.split, runner.seed, runner.noise, runner.env_kwargs, runner.expert)
        actors = [ray.remote(num_cpus=1)(EpisodeRunner).remote(*args) for _ in range(workers)]
        # small chunks keep every worker busy to the end; map() hands results back in order
        size = max(1, episodes // (4 * workers))
        chunks = [list(range(i, min(i + size, episodes))) for i in range(0, episodes, size)]
        for chunk in ActorPool(actors).map(lambda actor, c: actor.run.remote(c), chunks):
            yield from chunk
        for actor in actors:
            ray.kill(actor)
    finally:
        if started:
            ray.shutdown()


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
