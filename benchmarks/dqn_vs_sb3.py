"""tdrl DQN vs Stable-Baselines3 DQN: identical hyperparameters, interleaved, one thread each.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/dqn_vs_sb3.py --task cartpole --seeds 0 1 2
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/dqn_vs_sb3.py --task pong --steps 20000

Runs alternate (tdrl seed 0, SB3 seed 0, tdrl seed 1, ...) so both see the same machine load.
steps/s is env steps over the wall time of training only (tdrl: its whole loop, including its
logging and checkpoints; SB3: `learn()`); evaluation runs afterwards with the same episode
seeds for both: greedy/deterministic, CartPole 10 episodes, Pong whole games with real scores.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

import tdrl
from tdrl.algos.dqn import make_eval_env
from tdrl.evaluation import evaluate_policy

# rl-baselines3-zoo hyperparams/dqn.yml (CartPole-v1 and the "atari" block), in SB3's terms
SB3_CARTPOLE = dict(learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1_000,
                    gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128,
                    exploration_fraction=0.16, exploration_final_eps=0.04, max_grad_norm=10.0,
                    policy_kwargs=dict(net_arch=[256, 256]))
# the same in tdrl's terms (SB3's target interval of 10 env steps fires once per 128-update round)
TDRL_CARTPOLE = dict(lr=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1_000,
                     gamma=0.99, target_update_interval=128, train_freq=256, gradient_steps=128,
                     exploration_fraction=0.16, eps_end=0.04, max_grad_norm=10.0,
                     hidden_sizes=(256, 256), loss="huber")


def pong_settings(steps: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """The zoo's Atari block shrunk to a short run (buffer and learning_starts scaled down)."""
    starts, buffer = min(10_000, steps // 4), min(100_000, steps)
    sb3 = dict(learning_rate=1e-4, batch_size=32, buffer_size=buffer, learning_starts=starts,
               gamma=0.99, target_update_interval=1_000, train_freq=4, gradient_steps=1,
               exploration_fraction=0.1, exploration_final_eps=0.01, max_grad_norm=10.0,
               optimize_memory_usage=False)
    ours = dict(lr=1e-4, batch_size=32, buffer_size=buffer, learning_starts=starts, gamma=0.99,
                target_update_interval=250, train_freq=4, gradient_steps=1,
                exploration_fraction=0.1, eps_end=0.01, max_grad_norm=10.0, loss="huber",
                network="nature2015")  # SB3's CnnPolicy is the Nature 2015 network
    return sb3, ours


def run_tdrl(env: str, steps: int, seed: int, params: dict[str, Any], episodes: int,
             root: Path) -> dict[str, Any]:
    result = tdrl.train("dqn", env=env, total_steps=steps, seed=seed, eval_episodes=0,
                        eval_every=0, log_every=5_000, checkpoint_every=0,
                        run_dir=root / f"tdrl-{env.replace('/', '-')}-{seed}", use_preset=False,
                        progress=False, verbose=False, **params)
    ev = tdrl.evaluate(result.run_dir, episodes=episodes, seed=seed)
    return {"sps": result.summary["sps"], "cpu_sps": result.summary["cpu_sps"],
            "return": ev["return_mean"]}


def run_sb3(env: str, steps: int, seed: int, params: dict[str, Any], episodes: int,
            atari: bool, flush_denormal: bool = False) -> dict[str, Any]:
    import gymnasium as gym
    from stable_baselines3 import DQN
    from stable_baselines3.common.env_util import make_atari_env
    from stable_baselines3.common.vec_env import VecFrameStack

    if atari:
        import ale_py

        gym.register_envs(ale_py)
        venv = VecFrameStack(make_atari_env(env, n_envs=1, seed=seed, env_kwargs={
            "frameskip": 1, "repeat_action_probability": 0.0}), 4)
        model = DQN("CnnPolicy", venv, seed=seed, device="cpu", verbose=0, **params)
    else:
        model = DQN("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **params)
    torch.set_flush_denormal(flush_denormal)
    t0, cpu0 = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps)
    sps = steps / (time.perf_counter() - t0)
    cpu_sps = steps / (time.process_time() - cpu0)
    torch.set_flush_denormal(False)
    cfg = tdrl.api.resolve_config("dqn", env, use_preset=False)

    def policy(obs: Any) -> int:
        # SB3's CnnPolicy wants channels first, which tdrl's FrameStackObservation already is
        return int(model.predict(np.asarray(obs), deterministic=True)[0])

    ev = evaluate_policy(make_eval_env(cfg), policy, episodes, seed=seed)
    return {"sps": sps, "cpu_sps": cpu_sps, "return": ev["return_mean"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=["cartpole", "pong"], default="cartpole")
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--episodes", type=int, default=None)
    parser.add_argument("--record", action="store_true",
                        help="write the result to benchmarks/results/dqn/<task>_speed_vs_sb3.json")
    parser.add_argument("--sb3-flush-denormal", action="store_true",
                        help="also give SB3 tdrl's torch.set_flush_denormal(True) (extra runs)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.task == "cartpole":
        env, steps, atari = "CartPole-v1", args.steps or 50_000, False
        sb3_params, ours, episodes = SB3_CARTPOLE, TDRL_CARTPOLE, args.episodes or 10
    else:
        env, steps, atari = "ALE/Pong-v5", args.steps or 20_000, True
        (sb3_params, ours), episodes = pong_settings(steps), args.episodes or 1
    rows: list[tuple[int, dict[str, Any], dict[str, Any]]] = []
    extra: list[tuple[int, dict[str, Any], dict[str, Any]]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            ours_r = run_tdrl(env, steps, seed, ours, episodes, Path(tmp))
            print(f"tdrl seed {seed}: {ours_r['sps']:.0f} steps/s ({ours_r['cpu_sps']:.0f} per CPU "
                  f"s), eval return {ours_r['return']}", flush=True)
            sb3_r = run_sb3(env, steps, seed, sb3_params, episodes, atari)
            print(f"sb3  seed {seed}: {sb3_r['sps']:.0f} steps/s ({sb3_r['cpu_sps']:.0f} per CPU "
                  f"s), eval return {sb3_r['return']}", flush=True)
            rows.append((seed, ours_r, sb3_r))
            if args.sb3_flush_denormal:
                fd = run_sb3(env, steps, seed, sb3_params, episodes, atari, flush_denormal=True)
                print(f"sb3+flush seed {seed}: {fd['sps']:.0f} steps/s, eval return "
                      f"{fd['return']}", flush=True)
                extra.append((seed, ours_r, fd))
    print(f"\n{env}, {steps} env steps, torch threads {torch.get_num_threads()}")
    print("| seed | tdrl steps/s (per CPU s) | SB3 steps/s (per CPU s) | ratio wall (CPU) "
          "| tdrl eval return | SB3 eval return |")
    print("|---|---|---|---|---|---|")
    for seed, a, b in rows:
        print(f"| {seed} | {a['sps']:.0f} ({a['cpu_sps']:.0f}) | {b['sps']:.0f} "
              f"({b['cpu_sps']:.0f}) | {a['sps'] / b['sps']:.2f}× "
              f"({a['cpu_sps'] / b['cpu_sps']:.2f}×) | {a['return']:.1f} | {b['return']:.1f} |")
    ratio = np.mean([a["sps"] / b["sps"] for _, a, b in rows])
    cpu_ratio = np.mean([a["cpu_sps"] / b["cpu_sps"] for _, a, b in rows])
    print(f"mean speed ratio tdrl/SB3: {ratio:.2f}× wall clock, {cpu_ratio:.2f}× per CPU second")
    if args.record:
        from records import command_line, write_record  # benchmarks/ is on sys.path as the script's dir

        per_seed = [a["sps"] / b["sps"] for _, a, b in rows]
        se = float(np.std(per_seed, ddof=1) / np.sqrt(len(per_seed))) if len(per_seed) > 1 else None
        title = (f"DQN vs SB3 DQN, {env}, Nature network, {steps // 1000}k steps" if atari
                 else f"DQN vs SB3 DQN, {env}, {steps // 1000}k steps, zoo hyper-parameters")
        print("wrote", write_record(
            "dqn", f"{args.task}_speed_vs_sb3", title=title,
            metric="speed ratio tdrl / SB3 (env steps/s, wall)", value=round(float(ratio), 2),
            se=None if se is None else round(se, 2), seeds=list(args.seeds), n_episodes=episodes,
            command=command_line(), extra={
                "ratio_per_seed": [round(x, 2) for x in per_seed], "cpu_ratio": round(float(cpu_ratio), 2),
                "tdrl_sps": [round(a["sps"]) for _, a, _ in rows],
                "sb3_sps": [round(b["sps"]) for _, _, b in rows],
                "tdrl_eval_return": [a["return"] for _, a, _ in rows],
                "sb3_eval_return": [b["return"] for _, _, b in rows]}))
    if extra:
        ratio = np.mean([a["sps"] / b["sps"] for _, a, b in extra])
        print(f"mean speed ratio tdrl/(SB3 with flush-denormal): {ratio:.2f}× "
              + ", ".join(f"seed {s}: {b['sps']:.0f} steps/s, return {b['return']:.1f}"
                          for s, _, b in extra))


if __name__ == "__main__":
    main()
