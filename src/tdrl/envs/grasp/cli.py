"""``tdrl grasp``: command-line tools for the grasping task.

``tdrl grasp expert --episodes N --split train|test|shapes [--seed S] [--noise σ] [--json]``
rolls out the privileged expert and reports its success rate and speed;
``--env-kwargs motion=handover`` moves the object, ``--replan never`` makes the expert plan
once (open loop), ``--objects PATH`` grasps the user's own ``.urdf`` / ``.obj`` files.
``tdrl grasp bench --episodes N [--num-points P] [--json]`` times the env alone (random
actions drifting towards the object), separating step, reset and CPU time.
``tdrl grasp collect --episodes N --out DATA.npz [--split S] [--noise σ]`` writes expert
demonstrations (observations, actions, expert labels, goal poses, success) as a `.npz`; it
takes the same `--env-kwargs`, `--objects`, `--replan` and `--tilts-deg` as `expert`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from tdrl.config import cli_converter
from tdrl.envs.grasp.objects import SPLITS
from tdrl.errors import UserError

_REPLAN = ("always", "never")  # ExpertConfig.replan, without importing pybullet for --help


def _scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags shared by `expert` and `collect`: env kwargs, the user's objects, the replanning."""
    parser.add_argument("--env-kwargs", type=cli_converter("env_kwargs", dict), default={},
                        metavar="K=V,...", help="env options, e.g. motion=handover (GraspConfig)")
    parser.add_argument("--objects", default=None, metavar="PATH",
                        help="grasp these objects instead of --split's: a folder or glob of "
                             ".urdf files or .obj meshes")
    parser.add_argument("--replan", default="always", help="always: the expert re-reads the "
                        "object pose every step (closed loop); never: it plans once at reset "
                        "and executes that plan (open loop)")
    parser.add_argument("--tilts-deg", default=None, metavar="T[,T...]",
                        help="approach tilts of the goal set, degrees (default 0,20,35; 0: only "
                             "top-down grasps, as the GA-DDPG preset)")


class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """`--help` shows each flag's default, except where there is none to show (None, flags)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        # identity, not ==: a default of 0 (--seed) is a value to show, False is a flag's
        if action.default is None or action.default is False or action.required or \
                action.default == argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tdrl grasp", description=__doc__.splitlines()[0],
                                     formatter_class=_DefaultsFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    expert = sub.add_parser("expert", help="roll out the privileged expert and report success",
                            formatter_class=_DefaultsFormatter)
    expert.add_argument("--episodes", type=int, default=100, help="episodes to run (≥ 1)")
    # Not `choices=`: argparse's own error is a usage dump; ours names the fix in one line.
    expert.add_argument("--split", default="test", help=f"object set: {' | '.join(SPLITS)}")
    expert.add_argument("--seed", type=int, default=0, help="episode i uses reset(seed=S + i)")
    expert.add_argument("--noise", type=float, default=0.0,
                        help="DART noise: std of Gaussian noise on executed actions")
    expert.add_argument("--num-points", type=int, default=1024, help="points per observation")
    expert.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    _scenario_arguments(expert)
    collect = sub.add_parser("collect", help="write expert demonstrations to a .npz dataset",
                             formatter_class=_DefaultsFormatter)
    collect.add_argument("--episodes", type=int, default=100, help="episodes to run (≥ 1)")
    collect.add_argument("--out", type=Path, required=True, help="the .npz file to write")
    collect.add_argument("--split", default="train", help=f"object set: {' | '.join(SPLITS)}")
    collect.add_argument("--seed", type=int, default=0, help="episode i uses reset(seed=S + i)")
    collect.add_argument("--noise", type=float, default=0.0,
                         help="DART noise on executed actions (labels stay clean)")
    collect.add_argument("--num-points", type=int, default=1024, help="points per observation")
    collect.add_argument("--gripper-points", action="store_true",
                         help="observe the gripper's control points too")
    collect.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    collect.add_argument("--workers", type=int, default=1, metavar="N",
                         help="run episodes on N Ray workers (same dataset for any N; needs the "
                         "sweep extra)")
    _scenario_arguments(collect)
    bench = sub.add_parser("bench", help="time env steps and resets under random actions",
                           formatter_class=_DefaultsFormatter)
    bench.add_argument("--episodes", type=int, default=20, help="episodes to run (≥ 1)")
    bench.add_argument("--split", default="train", help=f"object set: {' | '.join(SPLITS)}")
    bench.add_argument("--num-points", type=int, default=1024, help="points per observation")
    bench.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return parser


def benchmark_env(episodes: int, split: str = "train", num_points: int = 1024, seed: int = 0
                  ) -> dict[str, Any]:
    """Time `PandaGraspEnv` under random actions whose z (approach) component is ≥ 0, so
    episodes get near the object and render it large, the camera's costly case."""
    from tdrl.envs.grasp.env import PandaGraspEnv  # imports pybullet: only when used

    env = PandaGraspEnv(split=split, num_points=num_points)
    rng = np.random.default_rng(seed)
    step_wall = step_cpu = reset_wall = 0.0
    steps = 0
    for i in range(episodes):
        tick = time.perf_counter()
        env.reset(seed=seed + i)
        reset_wall += time.perf_counter() - tick
        done = False
        while not done:
            action = rng.uniform(-1.0, 1.0, 6).astype(np.float32)
            action[2] = abs(action[2])
            tick, cpu_tick = time.perf_counter(), time.process_time()
            _, _, terminated, truncated, _ = env.step(action)
            step_wall += time.perf_counter() - tick
            step_cpu += time.process_time() - cpu_tick
            steps += 1
            done = terminated or truncated
    env.close()
    return {"split": split, "episodes": episodes, "num_points": num_points, "steps": steps,
            "step_ms": 1e3 * step_wall / steps, "steps_per_s": steps / step_wall,
            "steps_per_cpu_s": steps / step_cpu, "reset_ms": 1e3 * reset_wall / episodes,
            "steps_per_s_with_resets": steps / (step_wall + reset_wall)}


def _user_error(message: str) -> int:
    print(f"tdrl grasp: error: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit status (2 for a user error)."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # argparse already printed its message
        return int(exc.code or 0)
    if args.split not in SPLITS:
        return _user_error(f"unknown --split {args.split!r}; use one of {', '.join(SPLITS)}")
    if args.episodes < 1:
        return _user_error(f"--episodes must be at least 1, got {args.episodes}")
    if args.num_points < 1:
        return _user_error(f"--num-points must be at least 1, got {args.num_points}")
    if args.command == "bench":
        result = benchmark_env(args.episodes, args.split, args.num_points)
        print(json.dumps(result) if args.json else
              f"env on {args.split}: {result['steps_per_s']:.0f} steps/s "
              f"({result['steps_per_cpu_s']:.0f} per CPU-second), reset {result['reset_ms']:.0f} "
              f"ms, {result['steps_per_s_with_resets']:.0f} steps/s with resets")
        return 0
    if args.noise < 0.0:
        return _user_error(f"--noise must be ≥ 0 (a standard deviation), got {args.noise}")
    if args.replan not in _REPLAN:
        return _user_error(f"unknown --replan {args.replan!r}; use one of {', '.join(_REPLAN)}")
    try:
        env_kwargs, expert = _env_kwargs(args), _expert_config(args)
        if args.command == "collect":
            return _collect(args, env_kwargs, expert)
        return _expert(args, env_kwargs, expert)
    except UserError as e:  # e.g. none of --objects could be loaded
        return _user_error(str(e))


def _expert_config(args: argparse.Namespace) -> Any:
    """The ExpertConfig of --replan and --tilts-deg."""
    from tdrl.envs.grasp.expert import ExpertConfig  # imports pybullet: only when used

    if args.tilts_deg is None:
        return ExpertConfig(replan=args.replan)
    try:
        return ExpertConfig(tilts_deg=tuple(float(t) for t in args.tilts_deg.split(",")),
                            replan=args.replan)
    except ValueError as e:  # not numbers, or out of range
        raise UserError(f"--tilts-deg {args.tilts_deg!r}: {e}; pass e.g. --tilts-deg 0,20") from e


def _env_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """--env-kwargs with --objects and --split folded in, checked against GraspConfig."""
    from tdrl.envs.grasp.env import GraspConfig  # imports pybullet: only when used

    kwargs = dict(args.env_kwargs)
    if args.objects is not None:
        kwargs["objects"] = args.objects
    args.split = kwargs.pop("split", args.split)
    if args.command == "collect":  # collect has its own flags for these two
        kwargs.setdefault("include_gripper_points", args.gripper_points)
    kwargs.setdefault("num_points", args.num_points)
    try:
        GraspConfig(split=args.split, **kwargs)
    except TypeError as e:  # an unknown key
        raise UserError(f"--env-kwargs {e}; the keys are GraspConfig's fields "
                        "(docs/grasping.md), e.g. motion=handover") from e
    except ValueError as e:
        raise UserError(f"--env-kwargs: {e}") from e
    return kwargs


def _expert(args: argparse.Namespace, env_kwargs: dict[str, Any], config: Any) -> int:
    from tdrl.envs.grasp.expert import run_expert_episodes  # imports pybullet: only when used

    result = run_expert_episodes(args.split, args.episodes, args.seed, noise=args.noise,
                                 expert=config, **env_kwargs)
    result["replan"] = args.replan
    result["env_kwargs"] = env_kwargs
    if args.json:
        print(json.dumps(result))
    else:
        where = args.split if args.objects is None else args.objects
        print(f"expert on {where}: success {result['success_rate']:.1%} over "
              f"{result['episodes']} episodes, {result['mean_steps']:.1f} steps/episode, "
              f"{result['steps_per_s']:.0f} env steps/s ({result['steps_per_cpu_s']:.0f} per "
              f"CPU-second), {result['expert_ms']:.2f} ms/label")
        if args.objects is not None:
            print("per object: " + ", ".join(f"{name} {ok}/{n}" for name, (ok, n)
                                             in result["per_object"].items()))
    return 0


def _collect(args: argparse.Namespace, env_kwargs: dict[str, Any], expert: Any) -> int:
    from tdrl.envs.grasp.collect import collect_demonstrations, save_demonstrations

    if args.workers < 1:
        return _user_error(f"--workers must be at least 1, got {args.workers}")
    data = collect_demonstrations(args.episodes, args.split, args.seed, args.noise,
                                  progress=not args.json, workers=args.workers,
                                  env_kwargs=env_kwargs, expert=expert)
    path = save_demonstrations(args.out, data)
    result = {"out": str(path), "episodes": args.episodes, "steps": len(data["rew"]),
              "success_rate": float(data["episode_success"].mean()), "split": args.split,
              "noise": args.noise}
    print(json.dumps(result) if args.json else
          f"wrote {result['steps']} steps of {args.episodes} expert episodes to {path} "
          f"(success {result['success_rate']:.1%})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
