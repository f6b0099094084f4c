"""The Python API: the same train / evaluate the CLI runs, callable from a notebook.

    import tdrl
    result = tdrl.train("q_learning", env="tdrl/GridWorld-v0", total_steps=20_000, seed=1)
    print(result.run_dir, result.summary)
    print(tdrl.evaluate(result.run_dir, episodes=20))
"""

from __future__ import annotations

import contextlib
import linecache
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

from tdrl import checkpoint
from tdrl.config import from_dict, load_yaml
from tdrl.envs import check_custom_env, check_env_id, env_string, make_env, registered_outside, treat_as_data
from tdrl.errors import DISK_FULL_ERRNOS, CheckpointError, UserError
from tdrl.evaluation import Policy, evaluate_policy
from tdrl.registry import AlgoSpec, find_preset, get_algo
from tdrl.run import Run, read_run_config
from tdrl.tracking import TRACKERS
from tdrl.utils import resolve_device, set_threads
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
    warn_unusual(cfg)
    return cfg


def warn_unusual(cfg: Any) -> None:
    """One warning line for a config that is valid but will not do what it looks like."""
    starts = getattr(cfg, "learning_starts", None)  # off-policy configs only
    if isinstance(starts, int) and starts >= cfg.total_steps:
        print(f"warning: learning_starts ({starts}) >= total_steps ({cfg.total_steps}): the run "
              f"acts at random and makes no updates; lower --learning-starts or raise "
              f"--total-steps", file=sys.stderr)


def train(algo: str | None = None, env: Any = None, *, config: str | Path | None = None,
          run_dir: str | Path | None = None, resume: str | Path | None = None,
          progress: bool = True, use_preset: bool = True, verbose: bool = True,
          track: str = "none", **overrides: Any) -> TrainResult:
    """Train `algo` on `env`; keyword overrides are config fields (`total_steps=10_000`);
    `track="wandb"` also logs to Weights & Biases (offline unless WANDB_MODE says otherwise).

    `env` is an env string (an id, `module:EnvId-v0`, `module:ClassName`), a `gymnasium.Env`
    subclass or a function returning an env (see `tdrl.envs.env_string`)."""
    notes: list[str] = []
    if track not in TRACKERS:  # before a run dir exists
        raise UserError(f"--track takes one of {', '.join(TRACKERS)}, got '{track}'")
    env = env_string(env, notes)
    if resume is not None:
        treat_as_data(resume)  # an env module inside the run dir is never imported
        from tdrl.multiseed import refuse_one_seed_of_a_group

        refuse_one_seed_of_a_group(resume)
        saved_algo, saved = read_run_config(Path(resume))
        if algo is not None and algo != saved_algo:
            raise UserError(f"run '{resume}' was trained with '{saved_algo}', not '{algo}'")
        algo = saved_algo
        spec = get_algo(algo)
        cfg = from_dict(spec.config_cls(), {**saved, **overrides}, source=f"{resume}/config.yaml")
        warn_unusual(cfg)
        # a resume that fails before its first checkpoint leaves the run as it was
        saved_config = (Path(resume) / "config.yaml").read_bytes()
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
        run.track(track)
    except UserError:
        run.close()
        raise
    try:
        summary = _train_keeping_config(spec, cfg, run, saved_config if resume else None)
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
                                                     run.checkpoint_dir, e.errno)) from None
    except UserError:
        run.close()
        # refused before any checkpoint or log row (e.g. an unsupported action space): leave no
        # empty run
        if resume is None and fresh_dir and run.start_step == 0 and not run.last_logged and \
                checkpoint.latest_checkpoint(run.checkpoint_dir) is None:
            shutil.rmtree(run.dir, ignore_errors=True)
        raise
    except (RuntimeError, KeyError, ValueError) as e:
        if resume is None or not _raised_applying_state(e):
            raise
        run.close()
        raise _mismatch(checkpoint.checkpoint_path(run.checkpoint_dir, run.start_step), e) from e
    run.close()
    return TrainResult(run_dir=run.dir, config=cfg, summary=summary)


def _train_keeping_config(spec: AlgoSpec, cfg: Any, run: Run, saved_config: bytes | None
                          ) -> dict[str, Any]:
    """The algorithm's train; when a resume fails before writing a checkpoint (a state that does
    not fit the new flags, say), config.yaml gets its old contents back."""
    try:
        return spec.train_fn()(cfg, run)
    except BaseException:
        latest = checkpoint.latest_checkpoint(run.checkpoint_dir)
        newest = checkpoint.list_checkpoints(run.checkpoint_dir)[-1][0] if latest else 0
        if saved_config is not None and newest <= run.start_step:
            (run.dir / "config.yaml").write_bytes(saved_config)
        raise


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
    ckpt = find_checkpoint(path, checkpoint_file)
    return _from_payload(checkpoint.load(ckpt), device, ckpt)


# functions (and the words on a line) that apply a checkpoint's state to live objects: a
# RuntimeError / KeyError / ValueError raised there means the checkpoint and config disagree
_APPLYING = ("load_state_dict", "restore", "set_rng_state", "set_state", "load_policy",
             "resume_state", "load_networks")


def _raised_applying_state(error: BaseException) -> bool:
    """Did `error` come from restoring a checkpoint (rather than from training after it)?"""
    tb = error.__traceback__
    while tb is not None:
        code = tb.tb_frame.f_code
        line = linecache.getline(code.co_filename, tb.tb_lineno)
        if any(word in code.co_name or word in line for word in _APPLYING):
            return True
        tb = tb.tb_next
    return False


def _mismatch(path: Path | str, error: BaseException) -> CheckpointError:
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    first = lines[0] if lines else ""
    if first.endswith(":") and len(lines) > 1:  # load_state_dict: "Error(s) in ...:" then what
        first = f"{first} {lines[1]}"
    first = first if len(first) <= 240 else first[:237] + "..."
    detail = f"{type(error).__name__}: {first}" if first else type(error).__name__
    return CheckpointError(f"checkpoint {path} does not match this config ({detail}); resume "
                           f"with the run's own config or start a new run")


def _from_payload(payload: dict[str, Any], device: str, path: Path | str = "checkpoint"
                  ) -> tuple[AlgoSpec, Any, Policy]:
    spec = get_algo(payload["algo"])
    cfg = from_dict(spec.config_cls(), payload["config"], source=f"the config stored in {path}")
    target = _eval_device(device)
    try:
        policy = spec.policy_loader()(payload, device=target)
    except (RuntimeError, KeyError, ValueError) as e:
        if isinstance(e, UserError):
            raise
        raise _mismatch(path, e) from e
    return spec, cfg, policy


def _eval_device(device: str) -> str:
    """'cpu' / 'cuda' / 'cuda:N' for a policy loader; `auto` resolved; CUDA on a machine
    without it is the same one line training gives."""
    from tdrl.config import DEVICES

    if device not in DEVICES and not device.startswith("cuda:"):
        raise UserError(f"--device must be one of {', '.join(DEVICES)} or cuda:N, got '{device}'")
    try:
        return str(resolve_device(device))
    except RuntimeError as e:  # cuda:x and the like: torch.device's own parse error
        raise UserError(f"--device '{device}' is not a torch device; use cpu, cuda or cuda:0") from e


def evaluate(path: str | Path, episodes: int | None = None, *, checkpoint_file: str | Path | None = None,
             seed: int | None = None, video_dir: str | Path | None = None, device: str = "cpu",
             env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run the stored policy for whole episodes; return mean/std return and length, and which
    checkpoint (file, step) and seed they measure."""
    ckpt = find_checkpoint(path, checkpoint_file)
    # the run dir is data: an env module inside it is never imported (a lone .pt carries none)
    if Path(path).is_dir() or ckpt.parent.name == "checkpoints":
        treat_as_data(path if Path(path).is_dir() else ckpt.parent.parent)
    payload = checkpoint.load(ckpt)
    spec, cfg, policy = _from_payload(payload, device, ckpt)
    episodes = episodes if episodes is not None else max(cfg.eval_episodes, 1)
    if episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {episodes}")
    if seed is not None and not 0 <= seed < 2**63:  # what NumPy's seeding takes
        raise UserError(f"--seed must be in [0, 2**63), got {seed}")
    kwargs = {**cfg.env_kwargs, **(env_kwargs or {})}
    render_mode = "rgb_array" if video_dir is not None else None
    if video_dir is not None:
        try:  # now, not after the first episode
            Path(video_dir).mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UserError(f"cannot create the --video folder '{video_dir}' ({e.strerror or e}); "
                            f"pass a folder that can be written") from e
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
