"""tdrl vs Stable-Baselines3 on DDPG, TD3 and SAC: steps/s side by side, returns at equal steps.

Both libraries run in this one process, one after the other per (env, algo, repeat), with one
intra-op thread each and the same hyperparameters (listed in `matched`). Reported per run:

- sps_upd_cpu: env steps after `learning_starts` (each one env step + one gradient step) per
  second of this process's CPU time. With one thread each this is the cost of a training step,
  and other jobs on a shared machine barely disturb it, so the headline ratio uses it;
- sps_upd: the same steps per second of wall time;
- sps_total: all env steps / wall time of the whole training call (set-up, random warm-up);
- eval: mean return of the deterministic policy over the same evaluation episodes (tdrl's
  `evaluate_policy`, identical reset seeds for both libraries).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/offpolicy_vs_sb3.py \
        --envs Pendulum-v1 HalfCheetah-v5 --algos sac td3 ddpg --steps 6000 --learning-starts 1000

The machine is shared, so speed claims are ratios of runs that were interleaved in time.
"""

from __future__ import annotations

import argparse
import csv
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import tdrl
from tdrl.evaluation import evaluate_policy
from tdrl.utils import cpu_supports_bf16


def matched(algo: str, steps: int, learning_starts: int,
            hidden: tuple[int, ...] = (256, 256)) -> dict[str, Any]:
    """One hyperparameter set per algorithm, expressed in tdrl's names."""
    common = {"total_steps": steps, "learning_starts": learning_starts, "buffer_size": steps,
              "batch_size": 256, "gamma": 0.99, "rho": 0.995, "actor_hidden": hidden,
              "critic_hidden": hidden, "update_every": 1, "utd_ratio": 1.0}
    if algo == "sac":
        return common | {"actor_lr": 3e-4, "critic_lr": 3e-4, "alpha_lr": 3e-4, "alpha": 0.2,
                         "autotune_alpha": True}
    if algo == "td3":
        return common | {"actor_lr": 3e-4, "critic_lr": 3e-4, "action_noise": 0.1,
                         "target_noise": 0.2, "noise_clip": 0.5, "policy_delay": 2}
    return common | {"actor_lr": 1e-3, "critic_lr": 1e-3, "action_noise": 0.1}


Timing = tuple[float, float, float, Any]  # sps_upd_cpu, sps_upd, sps_total, policy


def run_tdrl(algo: str, env: str, hp: dict[str, Any], seed: int, root: Path) -> Timing:
    run_dir = root / f"tdrl-{algo}-{env}-{seed}-{hp.get('precision', 'auto')}"
    t0 = time.perf_counter()
    tdrl.train(algo, env, run_dir=run_dir, seed=seed, progress=False, verbose=False,
               use_preset=False, eval_episodes=0, log_every=100, checkpoint_every=0, **hp)
    wall = time.perf_counter() - t0
    with (run_dir / "metrics.csv").open() as f:
        rows = {int(r["step"]): r for r in csv.DictReader(f)}
    start, end = rows[hp["learning_starts"]], rows[max(rows)]
    n = max(rows) - hp["learning_starts"]
    cpu = float(end["charts/process_time"]) - float(start["charts/process_time"])
    sps_update = n / (float(end["wall_time"]) - float(start["wall_time"]))
    _, _, policy = tdrl.api.load(run_dir)
    return n / cpu, sps_update, hp["total_steps"] / wall, policy


def run_sb3(algo: str, env: str, hp: dict[str, Any], seed: int) -> Timing:
    import stable_baselines3 as sb3
    from stable_baselines3.common.noise import NormalActionNoise

    t0 = time.perf_counter()
    e = gym.make(env)
    n_act = e.action_space.shape[0]
    kwargs: dict[str, Any] = {
        "learning_starts": hp["learning_starts"], "buffer_size": hp["buffer_size"],
        "batch_size": hp["batch_size"], "gamma": hp["gamma"], "tau": 1.0 - hp["rho"],
        "train_freq": 1, "gradient_steps": 1, "seed": seed, "device": "cpu", "verbose": 0,
        "policy_kwargs": {"net_arch": list(hp["actor_hidden"])},
    }
    if algo == "sac":
        # SB3 takes one learning rate for actor, critics and α; ours are set equal
        model = sb3.SAC("MlpPolicy", e, learning_rate=hp["actor_lr"],
                        ent_coef=f"auto_{hp['alpha']}", **kwargs)
    else:
        noise = NormalActionNoise(np.zeros(n_act), hp["action_noise"] * np.ones(n_act))
        if algo == "td3":
            model = sb3.TD3("MlpPolicy", e, learning_rate=hp["actor_lr"], action_noise=noise,
                            policy_delay=hp["policy_delay"],
                            target_policy_noise=hp["target_noise"],
                            target_noise_clip=hp["noise_clip"], **kwargs)
        else:
            model = sb3.DDPG("MlpPolicy", e, learning_rate=hp["actor_lr"], action_noise=noise,
                             **kwargs)
    marks: dict[str, float] = {}

    def on_step(locals_: dict[str, Any], _globals: dict[str, Any]) -> bool:
        if locals_["self"].num_timesteps == hp["learning_starts"]:
            marks["start"], marks["cpu_start"] = time.perf_counter(), time.process_time()
        return True

    model.learn(total_timesteps=hp["total_steps"], callback=on_step)
    t_end, cpu_end = time.perf_counter(), time.process_time()
    n = hp["total_steps"] - hp["learning_starts"]
    return n / (cpu_end - marks["cpu_start"]), n / (t_end - marks["start"]), \
        hp["total_steps"] / (t_end - t0), (lambda obs: model.predict(obs, deterministic=True)[0])


def product_times(hidden: int, obs_dim: int, repeats: int = 300) -> None:
    """µs per float32 product (bias + x @ W, batch 256) without and with oneDNN's bf16 mode."""
    from tdrl.utils import matmul_precision

    g = torch.Generator().manual_seed(0)
    for k, m in ((hidden, hidden), (obs_dim, hidden)):
        x, w, bias = (torch.randn(256, k, generator=g), torch.randn(k, m, generator=g),
                      torch.randn(m, generator=g))
        cells = []
        for precision in ("fp32", "bf16"):
            with matmul_precision(precision):
                for _ in range(30):
                    torch.addmm(bias, x, w)
                t0 = time.process_time()
                for _ in range(repeats):
                    torch.addmm(bias, x, w)
            cells.append(f"{precision} {(time.process_time() - t0) / repeats * 1e6:.0f} µs")
        print(f"product 256×{k}×{m}: " + ", ".join(cells))


def profile_updates(algo: str, env: str, hidden: tuple[int, ...], n: int = 200,
                    rounds: int = 10) -> None:
    """ms per tdrl update in each precision, with `loss.backward(); step()` instead of
    `tdrl.fast.descend`, and with the bias fused into bf16 products (addmm/baddbmm, as before
    `tdrl.nets.linear`) (interleaved blocks, CPU time), then a torch.profiler table; random
    batches shaped like `env`'s data."""
    from torch.profiler import ProfilerActivity, profile

    import tdrl.fast
    import tdrl.nets
    from tdrl.algos import ddpg, sac, td3
    from tdrl.envs.spaces import check_spaces
    from tdrl.replay import Batch
    from tdrl.utils import flush_denormals, matmul_precision

    mod, cls = {"ddpg": (ddpg, ddpg.DDPG), "td3": (td3, td3.TD3), "sac": (sac, sac.SAC)}[algo]
    e = gym.make(env)
    spaces = check_spaces(e.observation_space, e.action_space, algo, env, actions="box")
    g = torch.Generator().manual_seed(0)
    d, k = spaces.obs_dim, spaces.act_dim

    def batch() -> Batch:
        return Batch(torch.randn(256, d, generator=g), torch.rand(256, k, generator=g) * 2 - 1,
                     torch.randn(256, generator=g), torch.randn(256, d, generator=g),
                     torch.zeros(256))

    def backward_and_step(opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    # tdrl.nets.linear/batched_linear add the bias after the product where bf16_products();
    # a stand-in returning False sends every product through addmm/baddbmm (the fused bias)
    lean_bias = tdrl.nets.bf16_products
    variants = {"fp32": ("fp32", tdrl.fast.descend, lean_bias),
                "bf16": ("bf16", tdrl.fast.descend, lean_bias),
                "bf16, backward+step": ("bf16", backward_and_step, lean_bias),
                "bf16, fused bias": ("bf16", tdrl.fast.descend, lambda: False)}
    agents = {name: cls(mod.Config(actor_hidden=hidden, critic_hidden=hidden), spaces)
              for name in variants}
    spent = dict.fromkeys(variants, 0.0)
    with flush_denormals():
        for _ in range(rounds):
            for name, (precision, step_fn, bias_after) in variants.items():
                mod.descend = step_fn  # what the agent's q/pi steps call
                tdrl.nets.bf16_products = bias_after  # what linear/batched_linear ask
                with matmul_precision(precision):
                    for _ in range(5):
                        agents[name].update(batch())
                    t0 = time.process_time()
                    for _ in range(n // rounds):
                        agents[name].update(batch())
                    spent[name] += time.process_time() - t0
        mod.descend, tdrl.nets.bf16_products = tdrl.fast.descend, lean_bias
        print(f"{algo} {env} {hidden}: " + ", ".join(
            f"{name} {t / (rounds * (n // rounds)) * 1e3:.2f} ms/update" for name, t in spent.items()))
        with matmul_precision("bf16"), profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(n):
                agents["bf16"].update(batch())
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=["Pendulum-v1", "HalfCheetah-v5"])
    parser.add_argument("--algos", nargs="+", default=["sac", "td3", "ddpg"])
    parser.add_argument("--steps", type=int, default=6_000)
    parser.add_argument("--learning-starts", type=int, default=1_000)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256],
                        help="hidden widths of every actor and critic")
    parser.add_argument("--precisions", nargs="+",
                        default=["fp32", "bf16"] if cpu_supports_bf16() else ["fp32"],
                        choices=["fp32", "bf16"],
                        help="tdrl's --precision for its updates' matrix products; each is run "
                             "against the same SB3 run (SB3 always runs as it ships: fp32); "
                             "bf16 only where oneDNN multiplies in bf16 (AVX512-BF16 or AMX)")
    parser.add_argument("--csv", type=Path, default=None, help="append one row per run here")
    parser.add_argument("--profile", action="store_true",
                        help="only time tdrl's products and updates (fp32, bf16, without descend) and "
                             "profile them (torch.profiler) for each env and algo")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.profile:
        for env in args.envs:
            product_times(args.hidden[-1], gym.make(env).observation_space.shape[0])
            for algo in args.algos:
                profile_updates(algo, env, tuple(args.hidden))
        return
    root = Path(tempfile.mkdtemp(prefix="tdrl-bench-"))
    header = ("env", "algo", "hidden", "seed", "precision", "tdrl_sps_upd_cpu",
              "sb3_sps_upd_cpu", "ratio_upd_cpu", "tdrl_sps_upd", "sb3_sps_upd", "ratio_upd",
              "tdrl_sps_total", "sb3_sps_total", "ratio_total", "tdrl_eval", "sb3_eval")
    print(" | ".join(header))
    try:
        for env in args.envs:
            for algo in args.algos:
                for seed in args.seeds:
                    hp = matched(algo, args.steps, args.learning_starts, tuple(args.hidden))
                    # SB3 between tdrl's runs, so a load change on the machine hits both
                    ours: dict[str, Timing] = {}
                    first, *rest = args.precisions
                    ours[first] = run_tdrl(algo, env, hp | {"precision": first}, seed, root)
                    theirs = run_sb3(algo, env, hp, seed)
                    for precision in rest:
                        ours[precision] = run_tdrl(algo, env, hp | {"precision": precision},
                                                   seed, root)
                    theirs_eval = evaluate_policy(gym.make(env), theirs[3], args.eval_episodes,
                                                  seed=seed)["return_mean"]
                    for precision, mine in ours.items():
                        mine_eval = evaluate_policy(gym.make(env), mine[3], args.eval_episodes,
                                                    seed=seed)["return_mean"]
                        cells = [env, algo, "x".join(map(str, args.hidden)), seed, precision]
                        for k in range(3):  # (tdrl, SB3, ratio) for upd_cpu, upd, total
                            cells += [f"{mine[k]:.0f}", f"{theirs[k]:.0f}",
                                      f"{mine[k] / theirs[k]:.2f}"]
                        cells += [f"{mine_eval:.0f}", f"{theirs_eval:.0f}"]
                        print(" | ".join(map(str, cells)), flush=True)
                        if args.csv is not None:
                            new = not args.csv.exists()
                            with args.csv.open("a", newline="") as f:
                                w = csv.writer(f)
                                if new:
                                    w.writerow(header)
                                w.writerow(cells)
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
