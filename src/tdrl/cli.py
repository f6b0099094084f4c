"""`tdrl` command line: train | eval | plot | list | grasp | sweep | report.

User errors print one line (`tdrl: error: ...`) and exit with code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import errno
import json
import signal
import sys
from pathlib import Path
from typing import Any

from tdrl.config import add_config_arguments, cli_converter, field_types, to_dict
from tdrl.errors import DISK_FULL_ERRNOS, UserError
from tdrl.utils import did_you_mean

EXAMPLES = """examples:
  tdrl train q_iteration --env tdrl/GridWorld-v0 --gamma 0.9
  tdrl train q_learning --env FrozenLake-v1 --env-kwargs is_slippery=true --total-steps 200000
  tdrl train --resume runs/q_learning-tdrl-GridWorld-v0-s0-20261214-120000
  tdrl train sac --env Pendulum-v1 --seeds 0-7 --run-dir runs/sac-seeds
  tdrl eval runs/q_learning-tdrl-GridWorld-v0-s0-20261214-120000 --episodes 20 --json
  tdrl plot runs/q_learning-* --out curves.png
  tdrl export runs/dqn-CartPole-v1-s0-20261214-120000 --format onnx --out policy.onnx
  tdrl train q_iteration --env tdrl/GridWorld-v0 --env-kwargs 'goal=[2,5],slip=0.1'
  tdrl sweep q_learning --env tdrl/GridWorld-v0 --seeds 0-4 --grid lr=0.1,0.5 --out sweeps/ql
  tdrl report sweeps/ql
  tdrl list
"""


class Parser(argparse.ArgumentParser):
    """argparse whose errors are one-line UserErrors instead of usage dumps, and which takes
    no abbreviations: `--checkpoint F.pt` must not quietly become `--checkpoint-every`."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # type: ignore[override]
        raise UserError(f"{message}; see `{self.prog} --help`")


def _train_parser(algo: str | None, defaults: dict[str, Any] | None, cls: type | None) -> Parser:
    p = Parser(prog=f"tdrl train {algo}" if algo else "tdrl train",
               description="Train an algorithm. Flags override the preset, which overrides the "
               "defaults; every config field is a flag.", add_help=False,
               formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EXAMPLES)
    p.add_argument("algo", nargs="?", help="algorithm name (see `tdrl list`)")
    p.add_argument("-h", "--help", action="store_true", help="show this help and exit")
    p.add_argument("--config", type=Path, help="YAML preset to use instead of the automatic one")
    p.add_argument("--no-preset", action="store_true", help="ignore configs/<algo>/<env>.yaml")
    p.add_argument("--run-dir", type=Path, help="where to write the run (default: runs/...)")
    p.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue a run from its last checkpoint")
    p.add_argument("--seeds", metavar="LIST", help="train these seeds (e.g. 0-7 or 0,3,5) in one "
                   "process, networks stacked (sac, td3, ddpg, dqn); each writes RUN_DIR/seed_<k>/")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.add_argument("--track", choices=["none", "wandb"], default="none",
                   help="also log to Weights & Biases (offline unless WANDB_MODE=online; "
                        "pip install 'tdrl[track]')")
    if cls is not None:
        group = p.add_argument_group(f"{algo} config")
        add_config_arguments(group, cls, defaults or {})  # type: ignore[arg-type]
    return p


def _split_known(parser: Parser, argv: list[str]) -> argparse.Namespace:
    ns, unknown = parser.parse_known_args(argv)
    if unknown:
        bad = next((u for u in unknown if u.startswith("-")), unknown[0])
        options = [o for a in parser._actions for o in a.option_strings]
        raise UserError(f"unknown option '{bad}'{did_you_mean(bad.split('=')[0], options)}; "
                        f"see `{parser.prog} --help`")
    return ns


def cmd_train(argv: list[str]) -> int:
    from tdrl.api import resolve_config, train
    from tdrl.multiseed import is_group_dir, read_group, refuse_one_seed_of_a_group, seed_dir
    from tdrl.registry import ALGOS, get_algo
    from tdrl.run import read_run_config

    # the algorithm is the first word; config flags are unknown to this first pass, so argparse
    # must not get the chance to take a flag's value ("--total-steps 500") for the positional
    algo = argv[0] if argv and not argv[0].startswith("-") else None
    first, _ = _train_parser(None, None, None).parse_known_args(argv[1:] if algo else argv)
    # a group of seeds (`--seeds`) keeps its config in its seeds' run dirs
    group = first.resume is not None and is_group_dir(first.resume)
    if first.resume is not None:
        refuse_one_seed_of_a_group(first.resume)
    resume_dir = seed_dir(first.resume, read_group(first.resume)[1][0]) if group else first.resume
    if algo is None and first.resume is not None:
        algo = read_run_config(resume_dir)[0]
    if algo is None:
        if first.help:
            _train_parser(None, None, None).print_help()
            print("\nalgorithms: " + ", ".join(ALGOS))
            return 0
        raise UserError("name an algorithm: `tdrl train ALGO` (one of: " + ", ".join(ALGOS) + ")")
    cls = get_algo(algo).config_cls()
    env_flag = next((argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--env"), None)
    env_flag = env_flag or next((a.split("=", 1)[1] for a in argv if a.startswith("--env=")), None)
    if first.resume is not None:
        defaults = read_run_config(resume_dir)[1]
    else:
        notes: list[str] = []
        defaults = to_dict(resolve_config(algo, env_flag, first.config,
                                          use_preset=not first.no_preset, notes=notes))
    parser = _train_parser(algo, defaults, cls)
    ns = _split_known(parser, argv)
    if ns.help:
        parser.print_help()
        return 0
    overrides = {k: getattr(ns, k) for k in field_types(cls) if hasattr(ns, k)}
    if group or ns.seeds is not None:
        return _train_seeds(algo, argv, ns, overrides)
    if ns.resume is not None:
        result = train(algo, resume=ns.resume, progress=not ns.quiet, track=ns.track,
                       **overrides)
    else:
        env = overrides.pop("env", None)
        result = train(algo, env, config=ns.config, run_dir=ns.run_dir, progress=not ns.quiet,
                       use_preset=not ns.no_preset, track=ns.track, **overrides)
    print(f"done: {_fmt(result.summary)}")
    print(f"results in {result.run_dir}  (tensorboard --logdir {result.run_dir.parent})")
    return 0


def _train_seeds(algo: str, argv: list[str], ns: argparse.Namespace,
                 overrides: dict[str, Any]) -> int:
    """`tdrl train ALGO --seeds LIST` and `tdrl train --resume GROUP_DIR`."""
    from tdrl.multiseed import parse_seeds, resume_seeds, train_seeds

    if any(a == "--seed" or a.startswith("--seed=") for a in argv):
        raise UserError("pass either --seed N (one run) or --seeds LIST (a group), not both")
    if ns.track != "none":
        raise UserError("--track is for one run; drop it with --seeds (each seed's metrics.csv "
                        "and TensorBoard events are in its run dir)")
    overrides.pop("seed", None)
    if ns.resume is not None:
        if ns.seeds is not None:
            raise UserError(f"--resume {ns.resume} continues the group's own seeds; drop --seeds")
        results = resume_seeds(ns.resume, progress=not ns.quiet, **overrides)
        group_dir = ns.resume
    else:
        seeds = parse_seeds(ns.seeds)
        env = overrides.pop("env", None)
        results = train_seeds(algo, env, seeds, config=ns.config, run_dir=ns.run_dir,
                              progress=not ns.quiet, use_preset=not ns.no_preset, **overrides)
        group_dir = results[0].run_dir.parent
    for result in results:
        print(f"seed {result.config.seed}: {_fmt(result.summary)}")
    print(f"results in {group_dir}/seed_<k>  (tensorboard --logdir {group_dir})")
    return 0


def _fmt(summary: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                     for k, v in summary.items())


def cmd_eval(argv: list[str]) -> int:
    from tdrl.api import evaluate
    p = Parser(prog="tdrl eval", description="Evaluate the latest (or a given) checkpoint.")
    p.add_argument("path", type=Path, help="run dir or checkpoint file")
    p.add_argument("--episodes", type=int, help="episodes to run (default: the config's eval_episodes)")
    p.add_argument("--checkpoint", type=Path, help="a specific checkpoint file of the run")
    p.add_argument("--seed", type=int, help="seed of the evaluation episodes")
    p.add_argument("--device", default="cpu", help="auto | cpu | cuda")
    p.add_argument("--env-kwargs", type=cli_converter("env_kwargs", dict), default={},
                   metavar="K=V,...", help="extra gymnasium.make kwargs; values are YAML/JSON, "
                   "e.g. split=test or goal=[3,6]")
    p.add_argument("--split", help="object split for grasping envs (train | test | shapes); "
                   "the same as --env-kwargs split=...")
    p.add_argument("--objects", metavar="PATH", help="grasping envs: the user's objects (a folder "
                   "or glob of .urdf / .obj files); the same as --env-kwargs objects=PATH")
    p.add_argument("--video", type=Path, metavar="DIR", help="record every episode as MP4 into DIR")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    ns = p.parse_args(argv)
    from tdrl.multiseed import is_group_dir, read_group

    if is_group_dir(ns.path):
        first = read_group(ns.path)[1][0]
        raise UserError(f"'{ns.path}' holds a group of seeds; evaluate one of them, e.g. "
                        f"tdrl eval {Path(ns.path) / f'seed_{first}'}")
    if ns.split is not None:
        ns.env_kwargs = {**ns.env_kwargs, "split": ns.split}
    if ns.objects is not None:
        ns.env_kwargs = {**ns.env_kwargs, "objects": ns.objects}
    result = evaluate(ns.path, ns.episodes, checkpoint_file=ns.checkpoint, seed=ns.seed,
                      video_dir=ns.video, device=ns.device, env_kwargs=ns.env_kwargs)
    if ns.json:
        print(json.dumps(result))
        return 0
    line = (f"{result['algo']} on {result['env']}: return {result['return_mean']:.3f} ± "
            f"{result['return_std']:.3f}, length {result['length_mean']:.1f} "
            f"over {result['episodes']} episodes (checkpoint step {result['step']}, "
            f"seed {result['seed']})")
    if "success_rate" in result:
        line += f", success {100 * result['success_rate']:.1f}% ± {100 * result['success_stderr']:.1f}"
    print(line)
    if ns.video:
        print(f"videos in {ns.video}")
    return 0


def cmd_plot(argv: list[str]) -> int:
    from tdrl.plotting import plot_learning_curves

    p = Parser(prog="tdrl plot", description="Learning curves of one or many runs (seeds shaded).")
    p.add_argument("run_dirs", type=Path, nargs="+", help="run directories")
    p.add_argument("--out", type=Path, help="PNG to write (default: learning_curves.png, or "
                   "inside the run dir for a single run)")
    p.add_argument("--metric", help="column of metrics.csv (default: eval/return_mean, "
                   "train/episode_return or dp/bellman_residual, whichever exists)")
    ns = p.parse_args(argv)
    from tdrl.multiseed import is_group_dir, read_group, seed_dir

    groups = [d for d in ns.run_dirs if is_group_dir(d)]
    default_out = groups[0] / "learning_curves.png" if ns.run_dirs == groups[:1] else None
    # a group of seeds (`train --seeds`) stands for its seeds' run dirs
    ns.run_dirs = [r for d in ns.run_dirs
                   for r in ([seed_dir(d, s) for s in read_group(d)[1]] if d in groups else [d])]
    out = ns.out or default_out or (ns.run_dirs[0] / "learning_curve.png"
                                    if len(ns.run_dirs) == 1 else Path("learning_curves.png"))
    print(f"wrote {plot_learning_curves(ns.run_dirs, out, ns.metric)}")
    return 0


def cmd_list(argv: list[str]) -> int:
    from tdrl.envs import import_quietly, tdrl_env_ids
    from tdrl.registry import ALGOS, list_presets

    Parser(prog="tdrl list", description="Algorithms, presets and tdrl's envs.").parse_args(argv)
    import_quietly("pybullet")  # its C code prints a build banner into stdout on import
    print("algorithms:")
    for spec in ALGOS.values():
        mark = "" if spec.available() else "  (not available in this build)"
        print(f"  {spec.name:12s} {spec.summary}{mark}")
    print("presets (configs/<algo>/<env>.yaml):")
    for algo, names in list_presets().items():
        print(f"  {algo:12s} {', '.join(names)}")
    print("tdrl envs:")
    for env_id in tdrl_env_ids():
        print(f"  {env_id}")
    return 0


def cmd_grasp(argv: list[str]) -> int:
    try:
        from tdrl.envs.grasp.cli import main as grasp_main
    except ModuleNotFoundError as e:
        raise UserError(f"`tdrl grasp` needs the grasp extra (missing '{e.name}'); "
                        f"run: pip install 'tdrl[grasp]'") from e
    return grasp_main(argv)


def _needs_sweep_extra(e: ModuleNotFoundError) -> UserError:
    return UserError(f"`tdrl sweep` and `tdrl report` need the sweep extra (missing '{e.name}'); "
                     f"run: pip install 'tdrl[sweep]'")


def cmd_sweep(argv: list[str]) -> int:
    try:
        import ray.tune  # noqa: F401  (checked here so the message names the extra)
    except ModuleNotFoundError as e:
        raise _needs_sweep_extra(e) from e
    from tdrl.experiments.sweep import main as sweep_main

    return sweep_main(argv)


def cmd_report(argv: list[str]) -> int:
    try:
        import rliable  # noqa: F401
    except ModuleNotFoundError as e:
        raise _needs_sweep_extra(e) from e
    from tdrl.experiments.report import main as report_main

    return report_main(argv)


def cmd_export(argv: list[str]) -> int:
    from tdrl.export import FORMATS, export_policy

    p = Parser(prog="tdrl export", description="Write a run's deterministic policy as one file "
               "mapping a batch of env observations (input 'obs') to env actions (output "
               "'action'), observation normalisation and action rescaling included.")
    p.add_argument("path", type=Path, help="run dir (its latest checkpoint) or checkpoint file")
    p.add_argument("--format", default="onnx", help=f"{' | '.join(FORMATS)} (default: onnx)")
    p.add_argument("--out", type=Path, required=True, help="file to write, e.g. policy.onnx")
    p.add_argument("--checkpoint", type=Path, help="a specific checkpoint file of the run")
    ns = p.parse_args(argv)
    print(f"wrote {export_policy(ns.path, ns.out, ns.format, checkpoint_file=ns.checkpoint)}")
    return 0


# an OSError with one of these and a file name is about a path, not a bug or a failing disk
_PATH_ERRNOS = (errno.ENOENT, errno.ENOTDIR, errno.EISDIR, errno.EEXIST, errno.EACCES, errno.EPERM,
                errno.EROFS)


def _ignore_file_size_signal() -> None:
    """Past `ulimit -f` the kernel sends SIGXFSZ, whose default action kills the process
    without a message; ignored, the write fails with EFBIG instead, which tdrl reports like a
    full disk (and a checkpoint write leaves the previous checkpoint intact)."""
    import threading

    if hasattr(signal, "SIGXFSZ") and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


COMMANDS = {"train": cmd_train, "eval": cmd_eval, "plot": cmd_plot, "list": cmd_list,
            "export": cmd_export, "grasp": cmd_grasp, "sweep": cmd_sweep, "report": cmd_report}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: tdrl {train,eval,plot,list,export,grasp,sweep,report} ...\n\n" + EXAMPLES)
        return 0
    if argv[0] == "--version":
        from tdrl import __version__

        print(f"tdrl {__version__}")
        return 0
    command = COMMANDS.get(argv[0])
    _ignore_file_size_signal()
    try:
        if command is None:
            raise UserError(f"unknown command '{argv[0]}'{did_you_mean(argv[0], COMMANDS)}; "
                            f"commands: {', '.join(COMMANDS)}")
        return command(argv[1:])
    except UserError as e:
        print(f"tdrl: error: {e}", file=sys.stderr)
        return getattr(e, "exit_code", 2)  # 130 / 143 after SIGINT / SIGTERM
    except OSError as e:  # `train` says how to resume; any other command can simply rerun
        if e.errno in _PATH_ERRNOS and e.filename:  # a path the user gave (--out, --video)
            print(f"tdrl: error: cannot use '{e.filename}': {e.strerror}; check the path and "
                  f"its permissions", file=sys.stderr)
            return 2
        if e.errno not in DISK_FULL_ERRNOS:
            raise
        from tdrl.checkpoint import disk_full_message  # torch only when it is needed

        what = f"could not write '{e.filename or 'output'}'"
        print(f"tdrl: error: {disk_full_message(what, None, e.errno)}", file=sys.stderr)
        return 2

