"""`tdrl train ALGO --seeds 0-7`: several seeds of one config trained in one process, their
networks stacked (`tdrl.loops.multiseed`); `tdrl train --resume DIR` continues the group.

    DIR/group.yaml     the algorithm and the seeds
    DIR/seed_<k>/      an ordinary run dir per seed: config.yaml with its own seed, metrics.csv,
                       checkpoints/ (`tdrl eval DIR/seed_<k>` evaluates it like any run)
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

from tdrl import checkpoint
from tdrl.api import TrainResult, resolve_config
from tdrl.config import from_dict, load_yaml, save_yaml
from tdrl.envs import check_custom_env
from tdrl.errors import CheckpointError, ConfigError, UserError
from tdrl.fast import keep_heap_memory
from tdrl.registry import AlgoSpec, get_algo
from tdrl.run import Run, read_run_config
from tdrl.utils import set_threads

GROUP_FILE = "group.yaml"
# the algorithms whose module has `train_seeds` (a stacked learner), and maybe `check_seeds(cfg)`
MULTISEED_ALGOS = ("sac", "td3", "ddpg", "dqn")


def parse_seeds(text: str) -> tuple[int, ...]:
    """'0-7' → 0..7; '0,3,7' and '0-2,9' work too (as `tdrl sweep --seeds`)."""
    from tdrl.experiments.sweep import parse_seeds as parse  # no Ray: sweep imports it lazily

    return parse(text)


def _check_algo(algo: str) -> AlgoSpec:
    spec = get_algo(algo)
    if algo not in MULTISEED_ALGOS:
        raise UserError(f"--seeds trains {', '.join(MULTISEED_ALGOS)} in one process, not "
                        f"{algo}; train {algo} one seed at a time with --seed N (or use "
                        f"`tdrl sweep {algo} --seeds ...`)")
    return spec


def check_stackable(spec: AlgoSpec, cfg: Any) -> None:
    """A one-line error for a config whose seeds cannot train as one group (also what
    `tdrl sweep --stack-seeds` checks before its first trial)."""
    if cfg.num_envs != 1:
        raise ConfigError("--seeds gives each seed one env; drop --num-envs")
    check = getattr(spec.load_module(), "check_seeds", None)  # what the algorithm cannot stack
    if check is not None:
        check(cfg)


def is_group_dir(path: str | Path) -> bool:
    return (Path(path) / GROUP_FILE).is_file()


def refuse_one_seed_of_a_group(run_dir: str | Path) -> None:
    """A UserError for `--resume DIR/seed_<k>`: alone, that seed would go on with other noise
    draws than the group's, so only the group resumes."""
    group = Path(run_dir).parent
    if is_group_dir(group):
        raise UserError(f"'{run_dir}' is one seed of the group '{group}'; resume the group: "
                        f"tdrl train --resume {group}")


def read_group(path: str | Path) -> tuple[str, list[int]]:
    """(algo, seeds) of a group dir."""
    data = load_yaml(Path(path) / GROUP_FILE)
    return str(data["algo"]), [int(s) for s in data["seeds"]]


def seed_dir(group_dir: Path, seed: int) -> Path:
    return group_dir / f"seed_{seed}"


def default_group_dir(algo: str, env: str, seeds: tuple[int, ...], root: Path = Path("runs")
                      ) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    span = f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else f"{seeds[0]}"
    base = root / f"{algo}-{env.replace('/', '-')}-seeds{span}-{stamp}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def train_seeds(algo: str, env: Any = None, seeds: tuple[int, ...] | str = (0,), *,
                config: str | Path | None = None, run_dir: str | Path | None = None,
                progress: bool = True, use_preset: bool = True, verbose: bool = True,
                **overrides: Any) -> list[TrainResult]:
    """Train `algo` once per seed in one process; keyword overrides are config fields (all but
    `seed`). Returns one `TrainResult` per seed, in the order of `seeds`."""
    spec = _check_algo(algo)
    seeds = parse_seeds(seeds) if isinstance(seeds, str) else tuple(seeds)
    if not seeds:
        raise UserError("--seeds needs at least one seed, e.g. --seeds 0-7")
    overrides.pop("seed", None)
    notes: list[str] = []
    cfg = resolve_config(algo, env, config, use_preset=use_preset, notes=notes, **overrides)
    check_custom_env(cfg.env, cfg.env_kwargs)
    check_stackable(spec, cfg)  # before any dir exists
    group_dir = Path(run_dir) if run_dir is not None else default_group_dir(algo, cfg.env, seeds)
    if is_group_dir(group_dir) or (group_dir / "config.yaml").exists():
        raise UserError(f"'{group_dir}' already holds a run; pass --resume {group_dir} to "
                        f"continue it or choose another --run-dir")
    cfgs = [dataclasses.replace(cfg, seed=s) for s in seeds]
    group_dir.mkdir(parents=True, exist_ok=True)
    save_yaml(group_dir / GROUP_FILE, {"algo": algo, "seeds": list(seeds)})
    runs: list[Run] = []
    try:
        for i, c in enumerate(cfgs):
            runs.append(Run.open(algo, c, seed_dir(group_dir, c.seed), progress=progress and i == 0))
    except BaseException:
        _close(runs)
        raise
    if verbose:
        for note in notes:
            print(note)
        print(f"run dirs: {group_dir}/seed_{{{','.join(map(str, seeds))}}}")
    return _train(spec, cfgs, runs, group_dir)


def resume_seeds(group_dir: str | Path, progress: bool = True, verbose: bool = True,
                 **overrides: Any) -> list[TrainResult]:
    """Continue a group from its seeds' last common checkpoint, exactly where it stopped."""
    group_dir = Path(group_dir)
    algo, seeds = read_group(group_dir)
    spec = _check_algo(algo)
    overrides.pop("seed", None)
    cfgs = []
    for s in seeds:
        _, saved = read_run_config(seed_dir(group_dir, s))
        cfgs.append(from_dict(spec.config_cls(), {**saved, **overrides},
                              source=f"{seed_dir(group_dir, s)}/config.yaml"))
    step = _common_step(group_dir, seeds)
    runs: list[Run] = []
    try:
        for i, (s, c) in enumerate(zip(seeds, cfgs, strict=True)):
            d, show = seed_dir(group_dir, s), progress and i == 0
            if step is None:  # killed before its first checkpoint: start over
                runs.append(Run(algo, c, d, progress_enabled=show))
                continue
            payload = checkpoint.load(checkpoint.checkpoint_path(d / "checkpoints", step), algo=algo)
            runs.append(Run(algo, c, d, resume_payload=payload, progress_enabled=show))
    except BaseException:
        _close(runs)
        raise
    if verbose:
        print(f"resuming {group_dir} ({len(seeds)} seeds) from step {step or 0}")
    return _train(spec, cfgs, runs, group_dir)


def _common_step(group_dir: Path, seeds: list[int]) -> int | None:
    """The newest step every seed has an intact checkpoint of (a kill while the group was
    writing its checkpoints can leave some seeds one checkpoint ahead)."""
    common: set[int] | None = None
    for s in seeds:
        folder = seed_dir(group_dir, s) / "checkpoints"
        checkpoint.ensure_writable(seed_dir(group_dir, s))
        checkpoint.clean_stale_temp(folder)
        steps = {step for step, path in checkpoint.list_checkpoints(folder)
                 if _intact(path)}
        common = steps if common is None else common & steps
    if common:
        return max(common)
    if any(checkpoint.list_checkpoints(seed_dir(group_dir, s) / "checkpoints") for s in seeds):
        raise CheckpointError(f"the seeds of '{group_dir}' have no checkpoint of one step in "
                              f"common; start the group again without --resume")
    print(f"group '{group_dir}' has no checkpoint yet; training it from step 0", file=sys.stderr)
    return None


def _intact(path: Path) -> bool:
    try:
        checkpoint.verify(path)  # the digest only: nothing is unpickled
    except CheckpointError:
        return False
    return True


def _train(spec: AlgoSpec, cfgs: list[Any], runs: list[Run], group_dir: Path
           ) -> list[TrainResult]:
    set_threads(getattr(cfgs[0], "threads", 1))
    keep_heap_memory()  # stacked activations are MB each: no page faults for every new one
    try:
        summaries = spec.load_module().train_seeds(cfgs, runs, group_dir)
    except KeyboardInterrupt:
        raise UserError(f"interrupted; continue with: tdrl train --resume {group_dir}") from None
    finally:
        _close(runs)
    return [TrainResult(run_dir=run.dir, config=cfg, summary=summary)
            for run, cfg, summary in zip(runs, cfgs, summaries, strict=True)]


def _close(runs: list[Run]) -> None:
    for run in reversed(runs):  # signal handlers were chained in opening order
        run.close()
