"""The Python API: the same train / evaluate the CLI runs, callable from a notebook.

    import tdrl
    result = tdrl.train("q_learning", env="tdrl/GridWorld-v0", total_steps=20_000, seed=1)
    print(result.run_dir, result.summary)
    print(tdrl.evaluate(result.run_dir, episodes=20))
"""

from __future__ import annotations

import contextlib
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

from tdrl import checkpoint
from tdrl.config import from_dict, load_yaml
from tdrl.envs import check_custom_env, check_env_id, env_string, make_env, registered_outside
from tdrl.errors import DISK_FULL_ERRNOS, UserError
from tdrl.evaluation import Policy, evaluate_policy
from tdrl.registry import AlgoSpec, find_preset, get_algo
from tdrl.run import Run, read_run_config
from tdrl.utils import set_threads
from tdrl.video import select_gl_backend


@dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    config: Any
    summary: dict[str, Any]


def resolve_config(algo: str, env: str | None = None, config: str | Path | None = None,
                   use_preset: bool = True, notes: list[str] | None = None,
                   **overrides: Any) -> Any:
    """Defaults < preset (auto-found for the env, or `config`) < overrides, validated once."""
    spec = get_algo(algo)
    cls = spec.config_cls()
    values: dict[str, Any] = {}
    preset_path = Path(config) if config is not None else None
    env_id = env or overrides.get("env")
    if preset_path is None and use_preset:
        default_env = getattr(cls, "env", None)  # the dataclass default
        preset_path = find_preset(algo, env_id or default_env or "")
    if preset_path is not None:
        values = load_yaml(preset_path)
        saved_algo = values.pop("algo", algo)
        if saved_algo != algo:
            raise UserError(f"preset '{preset_path}' is for '{saved_algo}', not '{algo}'; "
                            f"run `tdrl train {saved_algo} --config {preset_path}`")
        if notes is not None:
            notes.append(f"using preset {_short(preset_path)}")
    values.update(overrides)
    if env_id is not None:
        values["env"] = env_id
    cfg = from_dict(cls, values, source=str(preset_path) if preset_path else "config")
    check_env_id(cfg.env)
    return cfg


def train(algo: str | None = None, env: Any = None, *, config: str | Path | None = None,
          run_dir: str | Path | None = None, resume: str | Path | None = None,
          progress: bool = True, use_preset: bool = True, verbose: bool = True,
          **overrides: Any) -> TrainResult:
    """Train `algo` on `env`; keyword overrides are config fields (`total_steps=10_000`).

    `env` is an env string (an id, `module:EnvId-v0`, `module:ClassName`), a `gymnasium.Env`
    subclass or a function returning an env (see `tdrl.envs.env_string`)."""
    notes: list[str] = []
    env = env_string(env, notes)
    if resume is not None:
        saved_algo, saved = read_run_config(Path(resume))
        if algo is not None and algo != saved_algo:
            raise UserError(f"run '{resume}' was trained with '{saved_algo}', not '{algo}'")
        algo = saved_algo
        spec = get_algo(algo)
        cfg = from_dict(spec.config_cls(), {**saved, **overrides}, source=f"{resume}/config.yaml")
        run = Run.open(algo, cfg, Path(resume), resume=True, progress=progress)
        notes.append(f"resuming {resume} from step {run.start_step}")
    else:
        if algo is None:
            raise UserError("name an algorithm, e.g. `tdrl train q_learning`, or pass --resume RUN_DIR")
        spec = get_algo(algo)
        cfg = resolve_config(algo, env, config, use_preset=use_preset, notes=notes, **overrides)
        check_custom_env(cfg.env, cfg.env_kwargs)  # before a run dir exists
        if registered_outside(cfg.env):
            notes.append(f"note: '{cfg.env}' is registered by code tdrl cannot name; for tdrl eval "
                         f"and --resume to find it, pass env='<module that registers it>:{cfg.env}'")
        fresh_dir = run_dir is None or not Path(run_dir).exists()
        run = Run.open(algo, cfg, Path(run_dir) if run_dir else None, progress=progress)
    if verbose:
        for note in notes:
            print(note)
        print(f"run dir: {run.dir}")
    set_threads(getattr(cfg, "threads", 1))  # tabular methods have no torch threads
    try:
        summary = spec.train_fn()(cfg, run)
    except KeyboardInterrupt:
        run.close()
        raise UserError(f"interrupted; continue with: tdrl train --resume {run.dir}") from None
    except OSError as e:
        if e.errno not in DISK_FULL_ERRNOS:
            raise
        # a log or event file hit the full disk (a checkpoint says so itself, as CheckpointError)
        with contextlib.suppress(OSError):
            run.close()
        raise UserError(checkpoint.disk_full_message(f"could not write '{e.filename or run.dir}'",
                                                     run.checkpoint_dir)) from None
    except UserError:
        run.close()
        # refused before any checkpoint (e.g. an unsupported action space): leave no empty run
        if resume is None and fresh_dir and run.start_step == 0 and \
                checkpoint.latest_checkpoint(run.checkpoint_dir) is None:
            shutil.rmtree(run.dir, ignore_errors=True)
        raise
    run.close()
    return TrainResult(run_dir=run.dir, config=cfg, summary=summary)


def find_checkpoint(path: str | Path, checkpoint_file: str | Path | None = None) -> Path:
    """A run dir means its latest checkpoint; a file means itself."""
    path = Path(path)
    if checkpoint_file is not None:
        return Path(checkpoint_file)
    if path.is_dir():
        latest = checkpoint.latest_checkpoint(path / "checkpoints")
        if latest is None:
            raise UserError(f"'{path}' has no checkpoints/step_*.pt; train it first or pass a file")
        return latest
    if not path.exists():
        raise UserError(f"'{path}' does not exist; pass a run dir or a checkpoint file")
    return path


def load(path: str | Path, checkpoint_file: str | Path | None = None,
         device: str = "cpu") -> tuple[AlgoSpec, Any, Policy]:
    """(algorithm, config, deterministic policy) stored in a run dir or checkpoint."""
    return _from_payload(checkpoint.load(find_checkpoint(path, checkpoint_file)), device)


def _from_payload(payload: dict[str, Any], device: str) -> tuple[AlgoSpec, Any, Policy]:
    spec = get_algo(payload["algo"])
    cfg = from_dict(spec.config_cls(), payload["config"], source="checkpoint config")
    return spec, cfg, spec.policy_loader()(payload, device=device)


def evaluate(path: str | Path, episodes: int | None = None, *, checkpoint_file: str | Path | None = None,
             seed: int | None = None, video_dir: str | Path | None = None, device: str = "cpu",
             env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run the stored policy for whole episodes; return mean/std return and length, and which
    checkpoint (file, step) and seed they measure."""
    ckpt = find_checkpoint(path, checkpoint_file)
    payload = checkpoint.load(ckpt)
    spec, cfg, policy = _from_payload(payload, device)
    episodes = episodes if episodes is not None else max(cfg.eval_episodes, 1)
    if episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {episodes}")
    kwargs = {**cfg.env_kwargs, **(env_kwargs or {})}
    render_mode = "rgb_array" if video_dir is not None else None
    if video_dir is not None:
        select_gl_backend()  # before MuJoCo makes its renderer: headless EGL / OSMesa if needed
    module = spec.load_module()
    if hasattr(module, "make_eval_env"):  # e.g. Atari: whole games, unclipped rewards
        env = module.make_eval_env(cfg, render_mode=render_mode, **kwargs)
    else:
        env = make_env(cfg.env, render_mode=render_mode, **kwargs)
    seed = cfg.seed if seed is None else seed
    try:
        result = evaluate_policy(env, policy, episodes, seed=seed,
                                 video_dir=Path(video_dir) if video_dir else None)
    except gym.error.DependencyNotInstalled as e:  # e.g. toy-text rendering needs pygame
        raise UserError(f"rendering {cfg.env} needs a missing package ({e}); run: "
                        f"pip install 'tdrl[video]'") from e
    return {"algo": spec.name, "env": cfg.env, "checkpoint": str(ckpt),
            "step": int(payload["step"]), "seed": seed, **result}


def _short(path: Path) -> str:
    """A path relative to the working directory when it lies below it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)
