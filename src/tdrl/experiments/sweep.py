"""`tdrl sweep`: envs × grid points × seeds as Ray Tune trials, each an ordinary tdrl run dir.

    tdrl sweep q_learning --env tdrl/GridWorld-v0 --seeds 0-4 --grid lr=0.1,0.5 --out sweeps/ql

Ray Tune schedules the trials (locally, or on a cluster with `--address`), retries a trial whose
process dies (`--max-failures`) and restores an interrupted sweep (`--resume DIR`). Fault
tolerance uses tdrl's own checkpoints: a trial's run dir is fixed by its label, so a retried
trial finds its latest `checkpoints/step_N.pt` and continues with `tdrl train --resume`
semantics; where tdrl's resume is exact the retried trial ends identical to an uninterrupted one.

With `--stack-seeds` (SAC, TD3, DDPG and the other algorithms of `tdrl.multiseed`) the seeds of
one env × grid point are one trial: a `tdrl train ALGO --seeds` group in one process, its
networks stacked, under DIR/runs/<label>/seed_<k>; a retried group resumes from the newest step
all its seeds have checkpointed.
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import json
import math
import os
import re
import shutil
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from tdrl.errors import ConfigError, UserError
from tdrl.utils import did_you_mean

FORMAT = "tdrl-sweep-v1"
SWEEP_FILE = "sweep.json"
TRIAL_FILE = "trial.json"
TUNE_NAME = "tune"
REPORT_EVERY_S = 2.0  # how often a trial forwards its newest logged metrics to Tune

EXAMPLES = """examples:
  tdrl sweep q_learning --env tdrl/GridWorld-v0 --seeds 0-4 --grid lr=0.1,0.5 --out sweeps/ql
  tdrl sweep dqn --env CartPole-v1 --seeds 0-4 --grid double=false,true --total-steps 20000 --out sweeps/dqn
  tdrl sweep sac --env Pendulum-v1 --seeds 0-2 --grid 'critic_hidden=[64,64],[256,256]' --out sweeps/sac
  tdrl sweep td3 --env Pendulum-v1 --seeds 0-7 --stack-seeds --grid critic_lr=1e-3,3e-4 --out sweeps/td3
  tdrl sweep ppo --env CartPole-v1 --seeds 0-4 --out /shared/sweeps/ppo --address auto
  tdrl sweep --resume sweeps/dqn
  tdrl report sweeps/dqn
"""


@dataclass(frozen=True)
class Trial:
    """One run of the sweep: an env, a grid point, a seed, and its fully resolved config; with
    `seeds`, a group of those seeds trained in one process (`config` is the first seed's)."""

    label: str
    env: str
    overrides: dict[str, Any]
    seed: int
    config: dict[str, Any]
    seeds: list[int] | None = None

    def run_dirs(self, runs: Path) -> list[Path]:
        """The run dir of each of its seeds, under the sweep's DIR/runs."""
        if self.seeds is None:
            return [runs / self.label]
        from tdrl.multiseed import seed_dir

        return [seed_dir(runs / self.label, s) for s in self.seeds]


@dataclass(frozen=True)
class SweepSpec:
    algo: str
    envs: tuple[str, ...]
    grid: dict[str, list[Any]]
    seeds: tuple[int, ...]
    fixed: dict[str, Any]
    out: Path
    cpus_per_trial: float = 1.0
    max_failures: int = 2
    trials: tuple[Trial, ...] = field(default=())
    stack_seeds: bool = False

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "algo": self.algo, "envs": list(self.envs), "grid": self.grid,
                "seeds": list(self.seeds), "fixed": self.fixed,
                "cpus_per_trial": self.cpus_per_trial, "max_failures": self.max_failures,
                "stack_seeds": self.stack_seeds, "command": " ".join(sys.argv),
                "trials": [t.__dict__ for t in self.trials]}

    @classmethod
    def from_json(cls, data: dict[str, Any], out: Path) -> SweepSpec:
        return cls(data["algo"], tuple(data["envs"]), data["grid"], tuple(data["seeds"]),
                   data["fixed"], out, data["cpus_per_trial"], data["max_failures"],
                   tuple(Trial(**t) for t in data["trials"]), data.get("stack_seeds", False))


# ---- parsing and validation: everything is checked before Ray starts ----------------------


def parse_seeds(text: str) -> tuple[int, ...]:
    """'0-4' → 0..4; '0,3,7' and '0-2,9' work too."""
    seeds: list[int] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if m is None or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
            raise UserError(f"--seeds takes a range or list such as 0-4 or 0,1,2, got '{text}'")
        lo = int(m.group(1))
        seeds += range(lo, int(m.group(2) or lo) + 1)
    if not seeds:
        raise UserError(f"--seeds takes a range or list such as 0-4 or 0,1,2, got '{text}'")
    if len(set(seeds)) != len(seeds):
        raise UserError(f"--seeds {text} lists a seed twice; each seed once, e.g. --seeds 0-4")
    return tuple(seeds)


def _split_values(text: str) -> list[str]:
    """Split on commas outside [...] and {...}, so `critic_hidden=[64,64],[256,256]` is two values."""
    parts, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch in "[{") - (ch in "]}")
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    return [*parts, cur]


def _field_owners(name: str, exclude: str) -> list[str]:
    """The other algorithms whose Config has the field `name` (for a helpful error)."""
    from tdrl.config import field_types
    from tdrl.registry import ALGOS

    owners = []
    for spec in ALGOS.values():
        if spec.name == exclude:
            continue
        try:
            if name in field_types(spec.config_cls()):
                owners.append(spec.name)
        except (UserError, ImportError):  # an algorithm this build cannot import: no hint
            continue
    return owners


def check_field(algo: str, cls: type, name: str, flag: str) -> str:
    """The Config field `name` (dashes allowed) or a one-line error naming the fix."""
    from tdrl.config import field_types

    types_ = field_types(cls)
    key = name.strip().replace("-", "_")
    if key in ("seed", "env"):
        raise UserError(f"{flag} {name}: set {key}s with --{key}{'s 0-4' if key == 'seed' else ' ID'}, "
                        f"not {flag}")
    if key not in types_:
        owners = _field_owners(key, algo)
        where = f" (it is a field of {', '.join(owners)})" if owners else did_you_mean(key, types_)
        raise UserError(f"{flag} {name}: {algo} has no config field '{key}'{where}; "
                        f"its fields are listed by `tdrl train {algo} --help`")
    return key


def parse_grid(algo: str, items: list[str]) -> dict[str, list[Any]]:
    """`--grid FIELD=V1,V2` items → {field: [typed values]}, typed by the algorithm's Config."""
    from tdrl.config import cli_converter, coerce, field_types
    from tdrl.registry import get_algo

    cls = get_algo(algo).config_cls()
    grid: dict[str, list[Any]] = {}
    for item in items:
        if "=" not in item:
            raise UserError(f"--grid takes FIELD=V1,V2,..., got '{item}'; e.g. --grid lr=1e-3,3e-4")
        name, text = item.split("=", 1)
        key = check_field(algo, cls, name, "--grid")
        if key in grid:
            raise UserError(f"--grid {key} is given twice; list all its values once: --grid {key}=A,B")
        raws = _split_values(text)
        if not text.strip() or any(not r.strip() for r in raws):
            raise UserError(f"--grid {item} has an empty value; list values with commas, "
                            f"e.g. --grid {key}=A,B")
        hint = field_types(cls)[key]
        values = []
        for raw in (r.strip() for r in raws):
            try:
                if raw[0] in "[{":  # a list or mapping value, written in YAML flow style
                    values.append(coerce(key, yaml.safe_load(raw), hint))
                else:
                    values.append(cli_converter(key, hint)(raw))
            except (argparse.ArgumentTypeError, ConfigError, yaml.YAMLError) as e:
                first = str(e).splitlines()[0]
                raise UserError(f"--grid {key}: bad value '{raw}' ({first})") from None
        values = [list(v) if isinstance(v, tuple) else v for v in values]  # JSON-able
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
            raise UserError(f"--grid {key} lists a value twice; give each value once")
        grid[key] = values
    return grid


def _slug(value: Any) -> str:
    if isinstance(value, float):
        text = f"{value:g}"
    elif isinstance(value, (list, tuple)):
        text = "x".join(map(str, value))
    elif isinstance(value, dict):
        text = "_".join(f"{k}-{v}" for k, v in value.items())
    else:
        text = str(value)
    return re.sub(r"[^A-Za-z0-9.+-]", "_", text)


def trial_label(env: str, overrides: dict[str, Any], seed: int | str) -> str:
    parts = [env.replace("/", "-")] + [f"{k}={_slug(v)}" for k, v in overrides.items()] + [f"s{seed}"]
    return re.sub(r"[^A-Za-z0-9.=+_-]", "_", "_".join(parts))


def check_stackable(algo: str) -> None:
    """A one-line UserError unless `--stack-seeds` can train `algo` (each config's own limits
    are checked by `plan_trials`)."""
    from tdrl.multiseed import MULTISEED_ALGOS

    if algo not in MULTISEED_ALGOS:
        raise UserError(f"--stack-seeds trains {', '.join(MULTISEED_ALGOS)} as one process per "
                        f"grid point, not {algo}; drop --stack-seeds (one trial per seed)")


def plan_trials(algo: str, envs: tuple[str, ...], grid: dict[str, list[Any]], seeds: tuple[int, ...],
                fixed: dict[str, Any], stack_seeds: bool = False) -> tuple[Trial, ...]:
    """The Cartesian product envs × grid points × seeds, each config resolved and validated;
    with `stack_seeds`, one trial per env × grid point holding all the seeds."""
    from tdrl.api import resolve_config
    from tdrl.config import to_dict

    points = [dict(zip(grid, combo, strict=True)) for combo in itertools.product(*grid.values())]
    trials = []
    for env, point in itertools.product(envs, points):
        configs = []
        for seed in seeds:
            try:
                cfg = resolve_config(algo, env, **{**fixed, **point, "seed": seed})
            except ConfigError as e:
                where = ", ".join(f"{k}={v}" for k, v in point.items())
                raise ConfigError(f"{e} (in the trial on {env}{', ' + where if where else ''})") from None
            configs.append(to_dict(cfg))
        if stack_seeds:
            from tdrl.multiseed import check_stackable as check_group
            from tdrl.registry import get_algo

            check_group(get_algo(algo), resolve_config(algo, env, **{**fixed, **point,
                                                                      "seed": seeds[0]}))
            span = f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else f"{seeds[0]}"
            trials.append(Trial(trial_label(env, point, span), env, point, seeds[0], configs[0],
                                list(seeds)))
        else:
            trials += [Trial(trial_label(env, point, seed), env, point, seed, config)
                       for seed, config in zip(seeds, configs, strict=True)]
    labels = [t.label for t in trials]
    if len(set(labels)) != len(labels):
        dup = next(lbl for lbl in labels if labels.count(lbl) > 1)
        raise UserError(f"two trials would share the run dir '{dup}'; give distinct --env/--grid values")
    return tuple(trials)


# ---- one trial, inside a Ray worker --------------------------------------------------------


def latest_metrics(path: Path) -> dict[str, float]:
    """The newest value of every column of a metrics.csv being written (a half line is skipped)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return {}
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    latest: dict[str, float] = {}
    for row in csv.DictReader(io.StringIO(text)):
        for k, v in row.items():
            if k and v not in ("", None):
                try:
                    latest[k] = float(v)
                except ValueError:
                    continue
    return latest


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1, default=str))
    tmp.replace(path)


def run_trial(config: dict[str, Any]) -> None:
    """Ray Tune's trainable: train (or resume) one trial's run dir and forward its metrics."""
    from ray import tune

    from tdrl import checkpoint
    from tdrl.api import train

    trial = Trial(**config["trial"])
    run_dir = Path(config["out"]) / "runs" / trial.label
    # the metrics Tune is shown: the run's, or a group's first seed's
    metrics_csv = trial.run_dirs(run_dir.parent)[0] / "metrics.csv"
    info_path = run_dir / TRIAL_FILE
    info = _read_json(info_path)
    if info.get("status") == "done":  # finished before the driver was killed: report, no rerun
        tune.report({**latest_metrics(metrics_csv), **_numbers(info.get("summary", {}))})
        return
    resume = any(checkpoint.latest_checkpoint(d / "checkpoints") is not None
                 for d in trial.run_dirs(run_dir.parent))
    if not resume and run_dir.exists():  # died before its first checkpoint: nothing to keep
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    info = {"label": trial.label, "algo": config["algo"], "env": trial.env,
            "overrides": trial.overrides, "seed": trial.seed, "status": "running",
            "attempts": int(info.get("attempts", 0)) + 1, "pid": os.getpid(),
            "host": os.uname().nodename, "resumed": resume}
    _write_json(info_path, info)

    outcome: dict[str, Any] = {}

    def work() -> None:
        try:
            track = config.get("track", "none")
            if trial.seeds is not None:
                outcome["summary"] = _train_group(config["algo"], trial, run_dir, resume)
                return
            if resume:
                result = train(resume=run_dir, progress=False, verbose=False, track=track)
            else:
                fields = {k: v for k, v in trial.config.items() if k != "env"}
                result = train(config["algo"], trial.env, run_dir=run_dir, progress=False,
                               use_preset=False, verbose=False, track=track, **fields)
            outcome["summary"] = result.summary
        except BaseException as e:  # handed to the Tune thread, which raises it
            outcome["error"] = e

    # training runs in a helper thread so that this one can forward metrics while it runs
    worker = threading.Thread(target=work, name=f"tdrl-{trial.label}", daemon=True)
    worker.start()
    _forward_metrics(worker, metrics_csv)
    if "error" in outcome:
        info["status"] = "failed"
        info["error"] = (str(outcome["error"]) or repr(outcome["error"])).splitlines()[0]
        _write_json(info_path, info)
        raise outcome["error"]
    summary = outcome["summary"]
    info |= {"status": "done", "summary": _numbers(summary)}
    _write_json(info_path, info)
    tune.report({**latest_metrics(metrics_csv), **_numbers(summary)})


def _train_group(algo: str, trial: Trial, group_dir: Path, resume: bool) -> dict[str, Any]:
    """A stacked trial: its seeds as one `--seeds` group (resumed where a try left it); the
    summary is the seeds' mean of every number, and each seed's under `seed_<k>/`."""
    from tdrl.multiseed import resume_seeds, train_seeds

    assert trial.seeds is not None
    if resume:
        results = resume_seeds(group_dir, progress=False, verbose=False)
    else:
        fields = {k: v for k, v in trial.config.items() if k not in ("env", "seed")}
        results = train_seeds(algo, trial.env, tuple(trial.seeds), run_dir=group_dir,
                              progress=False, verbose=False, use_preset=False, **fields)
    numbers = [_numbers(r.summary) for r in results]
    summary: dict[str, Any] = {k.removeprefix("summary/"): sum(n[k] for n in numbers) / len(numbers)
                               for k in numbers[0]}
    for r, n in zip(results, numbers, strict=True):
        summary |= {f"seed_{r.config.seed}/{k.removeprefix('summary/')}": v for k, v in n.items()}
    return summary


def _forward_metrics(worker: threading.Thread, metrics_csv: Path) -> None:
    """While `worker` trains, hand Tune the newest logged values whenever the step advances."""
    from ray import tune

    last_step = -math.inf
    while worker.is_alive():
        worker.join(REPORT_EVERY_S)
        latest = latest_metrics(metrics_csv)
        if worker.is_alive() and latest.get("step", -math.inf) > last_step:
            last_step = latest["step"]
            tune.report(latest)


def _numbers(summary: dict[str, Any]) -> dict[str, float]:
    return {f"summary/{k}": float(v) for k, v in summary.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool)}


# ---- the driver ----------------------------------------------------------------------------


def _progress_callback(trials: tuple[Trial, ...], metric: str | None, every_s: float, quiet: bool):
    from ray import tune

    class SweepProgress(tune.Callback):
        """Prints a table of the trials (running / done / failed / retried) as the sweep goes."""

        def __init__(self) -> None:
            self.status = {t.label: "pending" for t in trials}
            self.step: dict[str, float] = {}
            self.value: dict[str, float] = {}
            self.retries: dict[str, int] = {}
            self.last_print = 0.0

        def _label(self, trial: Any) -> str:
            return trial.config["trial"]["label"]

        def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            self.status[self._label(trial)] = "running"

        def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict,
                            **info: Any) -> None:
            label = self._label(trial)
            self.step[label] = result.get("step", math.nan)
            key = metric or next((m for m in ("eval/return_mean", "train/episode_return")
                                  if m in result), None)
            if key and key in result:
                self.value[label] = result[key]

        def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            self.status[self._label(trial)] = "done"
            self.print_table(force=True)

        def on_trial_recover(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            label = self._label(trial)
            self.retries[label] = self.retries.get(label, 0) + 1
            self.status[label] = "retrying"
            print(f"trial {label} died; retrying it from its last checkpoint "
                  f"(retry {self.retries[label]})", flush=True)

        def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            self.status[self._label(trial)] = "failed"
            self.print_table(force=True)

        def on_step_end(self, iteration: int, trials: list, **info: Any) -> None:
            self.print_table()

        def print_table(self, force: bool = False) -> None:
            now = time.monotonic()
            if quiet or (not force and now - self.last_print < every_s):
                return
            self.last_print = now
            counts = {s: list(self.status.values()).count(s)
                      for s in ("running", "done", "failed", "retrying", "pending")}
            print(f"trials: {counts['running']} running, {counts['done']} done, {counts['failed']} "
                  f"failed, {counts['retrying']} retrying, {counts['pending']} pending "
                  f"(of {len(self.status)})", flush=True)
            width = max(len(s) for s in self.status)
            if any(s != "pending" for s in self.status.values()):
                print(f"  {'trial':<{width}}  {'status':<8}  {'step':>13}  "
                      f"{metric or 'return':>10}", flush=True)
            for label, status in self.status.items():
                if status == "pending":
                    continue
                step = self.step.get(label, math.nan)
                value = self.value.get(label, math.nan)
                retry = f"  retries {self.retries[label]}" if label in self.retries else ""
                print(f"  {label:<{width}}  {status:<8}  step {step:>8.0f}  {value:>10.4g}{retry}",
                      flush=True)

    return SweepProgress()


def _init_ray(address: str | None, cpus_per_trial: float) -> bool:
    """Join `address` or start a local Ray sized to the machine; True when this call started it."""
    import ray

    if ray.is_initialized():  # e.g. a test fixture or a notebook already holds one
        return False
    try:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            # address="local": always a Ray of our own; a bare ray.init() would join whatever
            # cluster `ray start` last left running on the host (even a stale one)
            ray.init(address="local", num_cpus=os.cpu_count(), include_dashboard=False,
                     log_to_driver=False)
    except ConnectionError as e:
        raise UserError(f"no Ray cluster at --address {address} ({str(e).splitlines()[0]}); start "
                        f"one with `ray start --head`, or leave out --address to run locally") from None
    cpus = ray.cluster_resources().get("CPU", 0)
    if cpus < cpus_per_trial:
        ray.shutdown()
        raise UserError(f"--cpus-per-trial {cpus_per_trial:g} is more than the {cpus:g} CPUs "
                        f"Ray has; pass --cpus-per-trial {max(cpus, 1):g} or fewer")
    return True


def run_sweep(spec: SweepSpec, address: str | None = None, resume: bool = False,
              quiet: bool = False, print_every_s: float = 15.0, track: str = "none") -> dict[str, int]:
    """Run (or, with resume, finish) a sweep; returns counts of done / failed trials.

    A new sweep writes DIR/sweep.json once Ray is up, so a wrong --address leaves nothing."""
    import ray
    from ray import tune

    out = spec.out.resolve()
    # Tune saves its experiment state at most every 10 s by default; a driver killed in
    # between would lose the trials it started since, so save more often (cheap: small files)
    os.environ.setdefault("TUNE_GLOBAL_CHECKPOINT_S", "2")
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    started = _init_ray(address, spec.cpus_per_trial)
    if not resume:
        out.mkdir(parents=True, exist_ok=True)
        _write_json(out / SWEEP_FILE, spec.to_json())
    try:
        trainable = tune.with_resources(run_trial, {"cpu": spec.cpus_per_trial})
        path = out / TUNE_NAME
        callback = _progress_callback(spec.trials, None, print_every_s, quiet)
        if resume and tune.Tuner.can_restore(str(path)):
            tuner = tune.Tuner.restore(str(path), trainable=trainable, resume_unfinished=True,
                                       resume_errored=True)
        else:
            if resume and path.exists():  # Tune saved no state yet; tdrl's run dirs hold it all
                shutil.rmtree(path)
            tuner = tune.Tuner(
                trainable,
                param_space={"algo": spec.algo, "out": str(out), "track": track,
                             "trial": tune.grid_search([t.__dict__ for t in spec.trials])},
                tune_config=tune.TuneConfig(trial_name_creator=_trial_name,
                                            trial_dirname_creator=_trial_name,
                                            # one process per CPU runs trial after trial: torch
                                            # and the env are imported once, not per trial
                                            reuse_actors=True),
                run_config=tune.RunConfig(
                    name=TUNE_NAME, storage_path=str(out), verbose=0, callbacks=[callback],
                    failure_config=tune.FailureConfig(max_failures=spec.max_failures)),
            )
        if not quiet:
            total = ray.cluster_resources().get("CPU", 0)
            n = len(spec.trials)
            print(f"sweep: {n} trial{'s' if n != 1 else ''} of {spec.algo} ({_shape(spec)}), "
                  f"{spec.cpus_per_trial:g} CPU each, on Ray with {total:g} CPUs; "
                  f"run dirs in {out / 'runs'}", flush=True)
        grid = tuner.fit()
    finally:
        if started:
            ray.shutdown()
    statuses = [_read_json(out / "runs" / t.label / TRIAL_FILE).get("status") for t in spec.trials]
    counts = {"trials": len(spec.trials), "done": statuses.count("done"),
              "failed": len(spec.trials) - statuses.count("done"), "tune_errors": grid.num_errors}
    return counts


def _trial_name(trial: Any) -> str:
    return trial.config["trial"]["label"]


def _shape(spec: SweepSpec) -> str:
    sizes = [f"{len(spec.envs)} env{'s' if len(spec.envs) > 1 else ''}"]
    sizes += [f"{len(v)} {k}" for k, v in spec.grid.items()]
    sizes.append(f"{len(spec.seeds)} seed{'s' if len(spec.seeds) > 1 else ''}"
                 + (" stacked in each trial" if spec.stack_seeds else ""))
    return " × ".join(sizes)


def load_spec(out: Path) -> SweepSpec:
    path = Path(out) / SWEEP_FILE
    data = _read_json(path)
    if data.get("format") != FORMAT:
        raise UserError(f"'{out}' holds no tdrl sweep ({SWEEP_FILE} missing or unreadable); "
                        f"pass the --out DIR of a `tdrl sweep`")
    return SweepSpec.from_json(data, Path(out))


# ---- command line --------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    from tdrl.cli import Parser

    p = Parser(prog="tdrl sweep", add_help=False, formatter_class=argparse.RawDescriptionHelpFormatter,
               description="Run envs × grid × seeds as Ray Tune trials; each trial is a tdrl run "
               "dir under DIR/runs. Every config field is also a flag (fixed for all trials).",
               epilog=EXAMPLES)
    p.add_argument("-h", "--help", action="store_true", help="show this help and exit")
    p.add_argument("--env", action="append", default=[], metavar="ID",
                   help="Gymnasium id; repeat for several envs")
    p.add_argument("--seeds", help="seeds, e.g. 0-4 or 0,1,2")
    p.add_argument("--stack-seeds", action="store_true",
                   help="train the seeds of each env × grid point as one trial, in one process "
                   "with their networks stacked (`tdrl train ALGO --seeds`; sac, td3, ddpg): "
                   "fewer trials, more env steps per CPU-second")
    p.add_argument("--grid", action="append", default=[], metavar="FIELD=V1,V2",
                   help="a config field and its values; repeat for a Cartesian product; list "
                   "values in brackets: critic_hidden=[64,64],[256,256]")
    p.add_argument("--out", type=Path, help="sweep directory (run dirs land in DIR/runs)")
    p.add_argument("--resume", type=Path, metavar="DIR", help="finish an interrupted sweep")
    p.add_argument("--address", help="join a Ray cluster: auto or HOST:PORT (default: start "
                   "a local Ray with every CPU)")
    p.add_argument("--cpus-per-trial", type=float, default=1.0, metavar="N",
                   help="CPUs Ray reserves for each trial (default 1)")
    p.add_argument("--max-failures", type=int, default=2, metavar="K",
                   help="retries of a trial whose process dies (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress table")
    p.add_argument("--track", choices=["none", "wandb"], default="none",
                   help="each trial also logs to Weights & Biases (offline unless WANDB_MODE=online)")
    return p


def main(argv: list[str]) -> int:
    from tdrl.cli import Parser, _split_known
    from tdrl.config import add_config_arguments
    from tdrl.registry import ALGOS, get_algo

    algo = argv[0] if argv and not argv[0].startswith("-") else None
    ns, rest = _parser().parse_known_args(argv[1:] if algo else argv)
    if ns.help:
        _parser().print_help()
        print("\nalgorithms: " + ", ".join(ALGOS))
        return 0
    if ns.resume is not None:
        if algo or ns.env or ns.grid or ns.seeds or ns.out or ns.stack_seeds or rest:
            raise UserError("--resume DIR takes no other sweep settings (they are in "
                            f"DIR/{SWEEP_FILE}); run `tdrl sweep --resume {ns.resume}`")
        spec = load_spec(ns.resume)
        counts = run_sweep(spec, ns.address, resume=True, quiet=ns.quiet, track=ns.track)
        return _finish(spec, counts)
    if algo is None:
        raise UserError("name an algorithm: `tdrl sweep ALGO --env ID --seeds 0-4 --out DIR` "
                        "(one of: " + ", ".join(ALGOS) + ")")
    cls = get_algo(algo).config_cls()
    fixed_parser = Parser(prog=f"tdrl sweep {algo}")
    add_config_arguments(fixed_parser, cls, {})
    fixed = vars(_split_known(fixed_parser, rest))
    if "seed" in fixed:
        raise UserError("tdrl sweep takes --seeds (e.g. --seeds 0-4), not --seed")
    fixed = {k: list(v) if isinstance(v, tuple) else v for k, v in fixed.items()}
    if not ns.env:
        raise UserError(f"name at least one env: `tdrl sweep {algo} --env ID`")
    if ns.seeds is None:
        raise UserError("choose the seeds: --seeds 0-4 (or 0,1,2)")
    if ns.out is None:
        raise UserError("choose where the sweep goes: --out DIR")
    if (ns.out / SWEEP_FILE).exists():
        raise UserError(f"'{ns.out}' already holds a sweep; finish it with `tdrl sweep --resume "
                        f"{ns.out}` or choose another --out")
    if ns.cpus_per_trial <= 0:
        raise UserError(f"--cpus-per-trial must be > 0, got {ns.cpus_per_trial:g}")
    if ns.max_failures < 0:
        raise UserError(f"--max-failures must be >= 0, got {ns.max_failures}")
    if ns.stack_seeds:
        check_stackable(algo)
        if ns.track != "none":
            raise UserError("--stack-seeds groups log to their run dirs only; drop --track, or "
                            "drop --stack-seeds to track every seed's trial")
    grid = parse_grid(algo, ns.grid)
    seeds = parse_seeds(ns.seeds)
    envs = tuple(dict.fromkeys(ns.env))
    trials = plan_trials(algo, envs, grid, seeds, fixed, ns.stack_seeds)
    spec = SweepSpec(algo, envs, grid, seeds, fixed, ns.out, ns.cpus_per_trial, ns.max_failures,
                     trials, ns.stack_seeds)
    counts = run_sweep(spec, ns.address, quiet=ns.quiet, track=ns.track)
    return _finish(spec, counts)


def _finish(spec: SweepSpec, counts: dict[str, int]) -> int:
    print(f"sweep done: {counts['done']} of {counts['trials']} trials finished, "
          f"{counts['failed']} not; runs in {spec.out / 'runs'}")
    if counts["failed"]:
        for t in spec.trials:
            info = _read_json(spec.out / "runs" / t.label / TRIAL_FILE)
            if info.get("error"):
                print(f"  {t.label}: {info['error']}")
        print(f"finish them with: tdrl sweep --resume {spec.out}")
        return 1
    print(f"statistics: tdrl report {spec.out}")
    return 0
