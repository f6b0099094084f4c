"""GA-DDPG and its ablations (Wang et al. 2021, Table 1) as config switches of one code path.

Every variant gets the same budget: the same expert dataset per seed (collected once by the
first variant, reused through `dataset`), the same pre-training updates and the same number of
later updates; the offline variant does its updates without collecting. Each run is evaluated
on held-out objects; the table reports success (%) ± standard error over all episodes of all
seeds (and the spread of the per-seed means).

    OMP_NUM_THREADS=1 python benchmarks/ga_ddpg_ablations.py --seeds 0 1 2 --eval-episodes 200
    # a smoke-sized pass:
    python benchmarks/ga_ddpg_ablations.py --seeds 0 --expert-episodes 20 --pretrain-updates 200 \
        --total-steps 200 --eval-episodes 10 --out runs/ablations-smoke
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

import tdrl

VARIANTS: dict[str, dict[str, Any]] = {
    "bc_offline": dict(online=False, dagger=False, use_rl=False, actor_aux=False,
                       critic_aux=False),
    "bc_dagger": dict(online=True, dagger=True, use_rl=False, actor_aux=False, critic_aux=False),
    "bc_dagger_aux": dict(online=True, dagger=True, use_rl=False, actor_aux=True,
                          critic_aux=False),
    "td3_bc_no_aux": dict(online=True, dagger=True, use_rl=True, actor_aux=False,
                          critic_aux=False),
    "ga_ddpg_no_critic_aux": dict(online=True, dagger=True, use_rl=True, actor_aux=True,
                                  critic_aux=False),
    "ga_ddpg": dict(online=True, dagger=True, use_rl=True, actor_aux=True, critic_aux=True),
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--expert-episodes", type=int, default=3_000)
    p.add_argument("--pretrain-updates", type=int, default=20_000)
    p.add_argument("--total-steps", type=int, default=15_000)
    p.add_argument("--eval-episodes", type=int, default=200)
    p.add_argument("--split", default="test", help="held-out split to evaluate on")
    p.add_argument("--dagger-label", choices=["expert", "approach"], default="approach",
                   help="DAgger action label on learner states (expert: back to the pre-grasp off "
                        "the corridor, which collapsed BC + DAgger to 2.5%% in RESULTS)")
    p.add_argument("--lam", type=float, default=0.005,
                   help="λ of the −Q term (RL variants; the preset's)")
    p.add_argument("--q-norm", type=lambda v: v.lower() in ("1", "true", "yes"), default=True,
                   help="divide Q by its batch mean |Q| in the actor loss (TD3+BC)")
    p.add_argument("--out", type=Path, default=Path("runs/ga_ddpg_ablations"))
    ns = p.parse_args()
    ns.out.mkdir(parents=True, exist_ok=True)
    results: dict[str, list[dict[str, Any]]] = {v: [] for v in ns.variants}
    for seed in ns.seeds:
        dataset: Path | None = None
        for name in ns.variants:
            run_dir = ns.out / f"{name}-s{seed}"
            extra = {"dataset": str(dataset)} if dataset else {"expert_episodes": ns.expert_episodes}
            t0 = time.perf_counter()
            tdrl.train("ga_ddpg", env="tdrl/PandaGrasp-v0", seed=seed, run_dir=run_dir,
                       pretrain_updates=ns.pretrain_updates, total_steps=ns.total_steps,
                       eval_episodes=0, eval_every=0, checkpoint_buffers=False,
                       dagger_label=ns.dagger_label, lam=ns.lam, q_norm=ns.q_norm,
                       progress=False, **VARIANTS[name], **extra)
            train_s = time.perf_counter() - t0
            dataset = dataset or run_dir / "expert_dataset.pt"
            ev = tdrl.evaluate(run_dir, ns.eval_episodes, env_kwargs={"split": ns.split})
            results[name].append({"seed": seed, "train_s": train_s,
                                  "success_rate": ev["success_rate"],
                                  "successes": [r > 0.5 for r in ev["returns"]]})
            print(f"{name} seed {seed}: success {100 * ev['success_rate']:.1f}% "
                  f"(train {train_s / 60:.1f} min)", flush=True)
            (ns.out / "results.json").write_text(json.dumps(results, indent=1))
    print(f"\n| variant | success on {ns.split} (%) ± s.e. | per-seed means | train min/run |")
    print("|---|---|---|---|")
    for name, rows in results.items():
        all_eps = np.concatenate([r["successes"] for r in rows]).astype(float)
        se = all_eps.std() / np.sqrt(len(all_eps))
        per_seed = ", ".join(f"{100 * r['success_rate']:.1f}" for r in rows)
        minutes = np.mean([r["train_s"] for r in rows]) / 60
        print(f"| {name} | {100 * all_eps.mean():.1f} ± {100 * se:.1f} (n={len(all_eps)}) | "
              f"{per_seed} | {minutes:.1f} |")


if __name__ == "__main__":
    main()
