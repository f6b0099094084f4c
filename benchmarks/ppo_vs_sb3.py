"""tdrl PPO vs Stable-Baselines3 PPO, side by side, same hyperparameters, same machine, one run.

    OMP_NUM_THREADS=1 python benchmarks/ppo_vs_sb3.py --envs CartPole-v1 HalfCheetah-v5 \
        --steps 100000 20000 --seeds 0 --out benchmarks/ppo_vs_sb3.json
    OMP_NUM_THREADS=1 python benchmarks/ppo_vs_sb3.py --envs ALE/Pong-v5 --steps 8192 \
        --seeds 0 1 --episodes 0 --record

Atari ids run the PPO Atari preset on both sides: the same preprocessing (frame skip 4 in the
wrapper, so the ALE env's own frameskip 1 and no sticky actions, 84×84 grey, 4 frames, a lost
life terminal, rewards clipped), and SB3's CnnPolicy with share_features_extractor=False, so
that policy and value each have their own Nature CNN as tdrl's have.

For each env and seed the two libraries train back to back (interleaved, so a neighbour's load
on a shared CPU hits both alike), each with one torch thread, from the rl-baselines3-zoo preset
(tdrl's configs/ppo/<env>.yaml translated to SB3 arguments). Reported per run: env steps per
second of `train` / `learn` (evaluation excluded) and the deterministic-policy return over the
same 10 evaluation episodes (same reset seeds) after the same number of steps. Both timers
include building the envs and networks; tdrl's also includes its CSV/TensorBoard logging and
the final checkpoint, SB3 runs with verbose=0 and no logger output. Steps/s counts the steps
each library actually ran (both round up to whole rollouts). Beside wall-clock steps/s each row
has `cpu_sps`, steps per CPU-second of the process (`time.process_time`): on a shared machine it
moves less with the neighbours' load than wall time does.
"""

from __future__ import annotations

import argparse
import importlib
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

import tdrl
from tdrl.envs import make_env
from tdrl.evaluation import evaluate_policy


def tdrl_run(env_id: str, steps: int, seed: int, episodes: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), time.process_time()
        result = tdrl.train("ppo", env_id, run_dir=Path(tmp) / "run", progress=False,
                            verbose=False, total_steps=steps, seed=seed, eval_episodes=0,
                            eval_every=0, checkpoint_every=0)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        ev = (tdrl.evaluate(result.run_dir, episodes=episodes, seed=1000 + seed) if episodes
              else {"return_mean": float("nan"), "return_std": float("nan")})
    done = result.summary["updates"] * result.config.n_steps * result.config.num_envs
    return {"sps": done / seconds, "seconds": seconds, "cpu_sps": done / cpu, "cpu_seconds": cpu,
            "steps_done": done, "eval_return": ev["return_mean"],
            "eval_std": ev["return_std"]}


def sb3_run(env_id: str, steps: int, seed: int, episodes: int) -> dict[str, Any]:
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    cfg = tdrl.api.resolve_config("ppo", env_id)
    atari = env_id.startswith("ALE/")
    # like tdrl.train: envs and networks are built inside the timer
    t0, c0 = time.perf_counter(), time.process_time()
    if atari:
        from stable_baselines3.common.env_util import make_atari_env
        from stable_baselines3.common.vec_env import VecFrameStack

        envs = VecFrameStack(make_atari_env(env_id, n_envs=cfg.num_envs, seed=seed, env_kwargs={
            "frameskip": 1, "repeat_action_probability": 0.0}), 4)
    else:
        envs = make_vec_env(env_id, n_envs=cfg.num_envs, seed=seed)
    if cfg.normalize_obs or cfg.normalize_reward:
        envs = VecNormalize(envs, norm_obs=cfg.normalize_obs, norm_reward=cfg.normalize_reward,
                            gamma=cfg.gamma)

    def schedule(value: float, anneal: bool) -> Any:
        return (lambda remaining: value * remaining) if anneal else value

    activation = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[cfg.activation]
    policy_kwargs: dict[str, Any] = (
        {"share_features_extractor": False, "ortho_init": cfg.ortho_init} if atari else {
            "net_arch": {"pi": list(cfg.hidden), "vf": list(cfg.hidden)},
            "activation_fn": activation, "ortho_init": cfg.ortho_init,
            "log_std_init": cfg.log_std_init})
    model = PPO("CnnPolicy" if atari else "MlpPolicy", envs, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
                n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda,
                clip_range=schedule(cfg.clip_range, cfg.anneal_clip),
                clip_range_vf=cfg.clip_range_vf, ent_coef=cfg.ent_coef, vf_coef=cfg.vf_coef,
                max_grad_norm=cfg.max_grad_norm if cfg.max_grad_norm is not None else 1e9,
                learning_rate=schedule(cfg.lr, cfg.anneal_lr),
                normalize_advantage=cfg.normalize_advantage, seed=seed, device="cpu",
                verbose=0, policy_kwargs=policy_kwargs)
    model.learn(total_timesteps=steps)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    norm = envs if isinstance(envs, VecNormalize) else None
    done = int(model.num_timesteps)  # SB3 rounds the step count up to whole rollouts, as tdrl
    if episodes == 0:
        return {"sps": done / seconds, "seconds": seconds, "cpu_sps": done / cpu,
                "cpu_seconds": cpu, "steps_done": done, "eval_return": float("nan"),
                "eval_std": float("nan")}

    def policy(obs: Any) -> Any:
        x = norm.normalize_obs(obs[None]) if norm is not None and cfg.normalize_obs else obs[None]
        return model.predict(x, deterministic=True)[0][0]

    ev = evaluate_policy(make_env(env_id), policy, episodes, seed=1000 + seed)
    return {"sps": done / seconds, "seconds": seconds, "cpu_sps": done / cpu, "cpu_seconds": cpu,
            "steps_done": done, "eval_return": ev["return_mean"], "eval_std": ev["return_std"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["CartPole-v1", "HalfCheetah-v5"])
    p.add_argument("--steps", nargs="+", type=int, default=[100_000, 20_000])
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--out", type=Path, default=Path("benchmarks/ppo_vs_sb3.json"))
    p.add_argument("--record", action="store_true",
                   help="also write benchmarks/results/pg/ppo_speed_vs_sb3_<env>.json per env")
    ns = p.parse_args()
    torch.set_num_threads(1)
    # one-time imports are no library's steps/s: the first torch.optim.Adam imports
    # torch._dynamo (~2 s), tdrl's logger imports TensorBoard, SB3 its own modules
    torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))])
    importlib.import_module("stable_baselines3")
    importlib.import_module("torch.utils.tensorboard")
    rows = []
    for env_id, steps in zip(ns.envs, ns.steps, strict=True):
        for seed in ns.seeds:
            for lib, fn in (("tdrl", tdrl_run), ("sb3", sb3_run)):
                r = fn(env_id, steps, seed, ns.episodes) | {"lib": lib, "env": env_id,
                                                            "seed": seed, "steps": steps}
                rows.append(r)
                print(json.dumps(r), flush=True)
    ns.out.parent.mkdir(parents=True, exist_ok=True)
    ns.out.write_text(json.dumps(rows, indent=1))
    print("\n| env | steps | tdrl steps/s | SB3 steps/s | ratio | CPU-time ratio | tdrl return "
          "| SB3 return |")
    print("|---|---|---|---|---|---|---|---|")
    for env_id, steps in zip(ns.envs, ns.steps, strict=True):
        t = [r for r in rows if r["env"] == env_id and r["lib"] == "tdrl"]
        s = [r for r in rows if r["env"] == env_id and r["lib"] == "sb3"]
        ts, ss = np.mean([r["sps"] for r in t]), np.mean([r["sps"] for r in s])
        cpu_ratio = np.mean([r["cpu_sps"] for r in t]) / np.mean([r["cpu_sps"] for r in s])
        print(f"| {env_id} | {steps} | {ts:.0f} | {ss:.0f} | {ts / ss:.2f}× | {cpu_ratio:.2f}× | "
              f"{np.mean([r['eval_return'] for r in t]):.1f} | "
              f"{np.mean([r['eval_return'] for r in s]):.1f} |")
        if ns.record:
            from records import command_line, write_record  # benchmarks/ is the script's dir

            print("wrote", write_record(
                "pg", f"ppo_speed_vs_sb3_{env_id.split('-')[0].lower().replace('ale/', '')}",
                title=f"PPO vs SB3 PPO, {env_id}, preset hyper-parameters",
                metric="speed ratio tdrl / SB3 (env steps/s, wall)", value=round(float(ts / ss), 2),
                seeds=list(ns.seeds), n_episodes=ns.episodes, command=command_line(),
                extra={"tdrl_sps": round(float(ts)), "sb3_sps": round(float(ss)),
                       "cpu_ratio": round(float(cpu_ratio), 2), "steps": steps,
                       "tdrl_eval_return": float(np.mean([r["eval_return"] for r in t])),
                       "sb3_eval_return": float(np.mean([r["eval_return"] for r in s]))}))


if __name__ == "__main__":
    main()
