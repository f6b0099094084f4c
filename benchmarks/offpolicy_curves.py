"""Learning curves of tdrl vs Stable-Baselines3 SAC with matched hyperparameters.

Both train in this process, one after the other, and are evaluated every `--eval-every` env
steps with the same deterministic-policy evaluation (`tdrl.evaluation.evaluate_policy`, same
reset seeds). Writes a PNG and prints the curves.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/offpolicy_curves.py --env Pendulum-v1 \
        --steps 15000 --seed 0 --out docs/img/sac_vs_sb3_pendulum.png
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch

import tdrl
from tdrl.evaluation import evaluate_policy
from tdrl.plotting import read_metrics

sys.path.insert(0, str(Path(__file__).parent))
from offpolicy_vs_sb3 import matched  # the benchmark's shared hyperparameters


def tdrl_curve(env: str, hp: dict[str, Any], seed: int, every: int, episodes: int, root: Path):
    run_dir = root / "tdrl"
    tdrl.train("sac", env, run_dir=run_dir, seed=seed, progress=False, verbose=False,
               use_preset=False, eval_episodes=episodes, eval_every=every,
               checkpoint_every=0, **hp)
    data = read_metrics(run_dir)
    keep = ~np.isnan(data["eval/return_mean"])
    return data["step"][keep], data["eval/return_mean"][keep]


def sb3_curve(env: str, hp: dict[str, Any], seed: int, every: int, episodes: int):
    import stable_baselines3 as sb3

    model = sb3.SAC("MlpPolicy", gym.make(env), learning_rate=hp["actor_lr"],
                    ent_coef=f"auto_{hp['alpha']}", learning_starts=hp["learning_starts"],
                    buffer_size=hp["buffer_size"], batch_size=hp["batch_size"],
                    gamma=hp["gamma"], tau=1.0 - hp["rho"], train_freq=1, gradient_steps=1,
                    seed=seed, device="cpu", verbose=0,
                    policy_kwargs={"net_arch": list(hp["actor_hidden"])})
    steps, returns = [], []

    def on_step(locals_: dict[str, Any], _globals: dict[str, Any]) -> bool:
        t = locals_["self"].num_timesteps
        if t % every == 0:
            result = evaluate_policy(gym.make(env),
                                     lambda o: model.predict(o, deterministic=True)[0],
                                     episodes, seed=seed)
            steps.append(t)
            returns.append(result["return_mean"])
        return True

    model.learn(total_timesteps=hp["total_steps"], callback=on_step)
    return np.asarray(steps), np.asarray(returns)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--steps", type=int, default=15_000)
    parser.add_argument("--learning-starts", type=int, default=1_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-every", type=int, default=1_000)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("docs/img/sac_vs_sb3_pendulum.png"))
    parser.add_argument("--record", action="store_true",
                        help="also write benchmarks/results/offpolicy/sac_vs_sb3_<env>_curve.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    hp = matched("sac", args.steps, args.learning_starts)
    with tempfile.TemporaryDirectory() as tmp:
        ours = tdrl_curve(args.env, hp, args.seed, args.eval_every, args.eval_episodes, Path(tmp))
    theirs = sb3_curve(args.env, hp, args.seed, args.eval_every, args.eval_episodes)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.plot(*ours, marker="o", label="tdrl SAC")
    ax.plot(*theirs, marker="s", label="Stable-Baselines3 SAC")
    ax.set_xlabel("env steps")
    ax.set_ylabel(f"eval return ({args.eval_episodes} episodes, deterministic)")
    ax.set_title(f"SAC on {args.env}, seed {args.seed}, matched hyperparameters")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    for name, (x, y) in (("tdrl", ours), ("sb3", theirs)):
        print(name, " ".join(f"{int(s)}:{r:.0f}" for s, r in zip(x, y, strict=True)))
    print(f"wrote {args.out}")
    if args.record:
        from records import command_line, write_record  # benchmarks/ is the script's dir

        print("wrote", write_record(
            "offpolicy", f"sac_vs_sb3_{args.env.split('-')[0].lower()}_curve",
            title=f"SAC learning curve vs SB3 SAC, {args.env}, matched hyper-parameters",
            metric=f"tdrl eval return at {args.steps // 1000}k steps", value=round(float(ours[1][-1])),
            seeds=[args.seed], n_episodes=args.eval_episodes, command=command_line(),
            extra={"steps": [int(x) for x in ours[0]], "tdrl": [round(float(r)) for r in ours[1]],
                   "sb3": [round(float(r)) for r in theirs[1]]}))


if __name__ == "__main__":
    main()
