"""Does a GA-DDPG critic rank actions? Act by the critic's best of K candidates and compare.

At every step of `tdrl eval`'s held-out episodes (same reset seeds), the deployed actor's action
μ(s) and K − 1 perturbed copies μ(s) + N(0, σ²) (clipped to [−1, 1]) are scored by the twin
critic, min(Q_φ1, Q_φ2), and the best-scoring one is executed. K = 1 is the run's own policy.
If the critic ranked actions near μ(s) well, a larger K would raise the success rate; if it
falls, the critic's action gradient (the actor's −λQ term) points the same wrong way.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ga_ddpg_critic_select.py RUN \
        --checkpoint RUN/checkpoints/step_N.pt --ks 1 16 --sigmas 0.1 --episodes 200
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from tdrl import checkpoint
from tdrl.algos.ga_ddpg import GADDPG, Config
from tdrl.algos.ga_ddpg_train import make_eval_env
from tdrl.config import from_dict
from tdrl.evaluation import Policy, evaluate_policy
from tdrl.replay.grasp import PointObs, obs_to_tensors


def critic_pick(critic: torch.nn.Module, obs: PointObs, mu: torch.Tensor, eps: torch.Tensor
                ) -> torch.Tensor:
    """argmax over {μ, μ + ε_1, …, μ + ε_{K−1}} (clipped to [−1, 1]) of min_i Q_φi(s, ·) for
    one state: obs a batch of one, mu (1, 6), eps (K − 1, 6); returns (6,). Candidate 0 is μ
    itself, so the pick never rates below it."""
    cand = torch.cat([mu, (mu + eps).clamp(-1.0, 1.0)])
    k = len(cand)
    many = PointObs(obs.points.expand(k, -1, -1), obs.time_left.expand(k, -1),
                    None if obs.gripper_points is None else obs.gripper_points.expand(k, -1, -1))
    q = critic(many, cand).min(dim=0).values  # (K,)
    return cand[int(q.argmax())]


def critic_select(agent: GADDPG, k: int, sigma: float, use_target: bool, seed: int) -> Policy:
    """a = argmax over {μ(s), μ(s) + ε_2, …, μ(s) + ε_K} of min_i Q_φi(s, a)."""
    actor = agent.deployed()
    critic = agent.critic_targ if use_target else agent.critic
    gen = torch.Generator().manual_seed(seed)

    def act(obs: dict[str, np.ndarray]) -> np.ndarray:
        with torch.no_grad():
            o = obs_to_tensors(obs)
            mu = actor(o)  # (1, 6)
            if k == 1:
                return mu[0].numpy()
            eps = sigma * torch.randn(k - 1, mu.shape[1], generator=gen)
            return critic_pick(critic, o, mu, eps).numpy()
    return act


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a ga_ddpg run directory")
    p.add_argument("--checkpoint", type=Path, default=None, help="default: the run's latest")
    p.add_argument("--ks", type=int, nargs="+", default=[1, 16])
    p.add_argument("--sigmas", type=float, nargs="+", default=[0.1])
    p.add_argument("--online-critic", action="store_true",
                   help="score with Q_φ instead of the Polyak-averaged Q_φtarg")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--split", default="test")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed, as `tdrl eval --seed`")
    ns = p.parse_args()
    path = ns.checkpoint or checkpoint.latest_checkpoint(ns.run / "checkpoints")
    if path is None:
        raise SystemExit(f"error: '{ns.run}' has no checkpoint")
    payload = checkpoint.load(path, algo="ga_ddpg")
    cfg = from_dict(Config, {k: v for k, v in payload["config"].items() if k != "algo"})
    raw = make_eval_env(cfg, split=ns.split, **cfg.env_kwargs).unwrapped
    agent = GADDPG(cfg, raw.config.max_translation, raw.max_rotation)
    raw.close()
    agent.load_networks(payload["state"]["agent"])
    agent.load_deployed(payload["state"]["agent"])  # a run with model selection deploys its pick
    for k in ns.ks:
        for sigma in ns.sigmas if k > 1 else [0.0]:
            env = make_eval_env(cfg, split=ns.split, **cfg.env_kwargs)  # evaluate_policy closes it
            result = evaluate_policy(env, critic_select(agent, k, sigma, not ns.online_critic,
                                                        ns.seed), ns.episodes, seed=ns.seed)
            print(json.dumps({"checkpoint": str(path), "K": k, "sigma": sigma,
                              "critic": "online" if ns.online_critic else "target",
                              "success_rate": result["success_rate"],
                              "success_stderr": result["success_stderr"],
                              "length_mean": result["length_mean"]}), flush=True)


if __name__ == "__main__":
    main()
