"""``tdrl grasp``: command-line tools for the grasping task.

``tdrl grasp expert --episodes N --split train|test|shapes [--seed S] [--noise σ] [--json]``
rolls out the privileged expert and reports its success rate and speed.
"""

from __future__ import annotations

import argparse
import json
import sys

from tdrl.envs.grasp.objects import SPLITS


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tdrl grasp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    expert = sub.add_parser("expert", help="roll out the privileged expert and report success")
    expert.add_argument("--episodes", type=int, default=100, help="episodes to run (≥ 1)")
    # Not `choices=`: argparse's own error is a usage dump; ours names the fix in one line.
    expert.add_argument("--split", default="test", help=f"object set: {' | '.join(SPLITS)}")
    expert.add_argument("--seed", type=int, default=0, help="episode i uses reset(seed=S + i)")
    expert.add_argument("--noise", type=float, default=0.0,
                        help="DART noise: std of Gaussian noise on executed actions")
    expert.add_argument("--num-points", type=int, default=1024, help="points per observation")
    expert.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return parser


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
    if args.noise < 0.0:
        return _user_error(f"--noise must be ≥ 0 (a standard deviation), got {args.noise}")
    if args.num_points < 1:
        return _user_error(f"--num-points must be at least 1, got {args.num_points}")

    from tdrl.envs.grasp.expert import run_expert_episodes  # imports pybullet: only when used

    result = run_expert_episodes(args.split, args.episodes, args.seed, noise=args.noise,
                                 num_points=args.num_points)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"expert on {args.split}: success {result['success_rate']:.1%} over "
              f"{result['episodes']} episodes, {result['mean_steps']:.1f} steps/episode, "
              f"{result['steps_per_s']:.0f} env steps/s, {result['expert_ms']:.2f} ms/label")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
