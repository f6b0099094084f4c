"""Draw the docs' pictures from the benchmark records (and the grid world's exact solution).

    python docs/_tools/figures.py          # writes docs/img/*.png

Every curve comes from a record under benchmarks/results/ (its `extra` holds the curve), so a
picture changes only when a record does.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
IMG = ROOT / "docs" / "img"
RESULTS = ROOT / "benchmarks" / "results"


def record(rid: str) -> dict:
    return json.loads((RESULTS / f"{rid}.json").read_text())


def seed_curves(rid: str, out: str, title: str, ylabel: str, key: str = "eval_return",
                target: float | None = None, target_label: str = "") -> None:
    r = record(rid)
    steps = np.asarray(r["extra"]["steps"]) / 1000
    fig, ax = plt.subplots(figsize=(7.4, 3.8))
    for seed, ys in r["extra"][key].items():
        ax.plot(steps, ys, marker="o", ms=3, lw=1.2, label=f"seed {seed}")
    if target is not None:
        ax.axhline(target, color="k", ls="--", lw=0.8, label=target_label)
    ax.set_xlabel("environment steps (thousands)")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=11)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(IMG / out, dpi=110)
    plt.close(fig)


def gridworld() -> None:
    from tdrl.algos.tabular import greedy_policy, q_iteration
    from tdrl.envs.gridworld import GridWorld

    env = GridWorld()
    model = env.model()
    Q, _ = q_iteration(model, gamma=0.9)
    V, pi = Q.max(1), greedy_policy(Q)
    rows, cols = env.shape
    terminal = np.zeros(rows * cols, dtype=bool)
    terminal[env.index(*env.goal)] = True
    v = np.ma.masked_array(V.reshape(rows, cols), mask=terminal.reshape(rows, cols))
    fig, ax = plt.subplots(figsize=(8.4, 4.6))
    im = ax.imshow(v, cmap=plt.get_cmap("viridis").with_extremes(bad="#444444"))
    arrows = {0: (-1, 0), 1: (0, 1), 2: (1, 0), 3: (0, -1)}
    for s in range(rows * cols):
        r, c = divmod(s, cols)
        if terminal[s]:
            ax.text(c, r, "R:1", ha="center", va="center", color="w", fontsize=8)
            continue
        dx, dy = arrows[int(pi[s])]
        ax.annotate("", xy=(c + 0.3 * dx, r + 0.3 * dy), xytext=(c - 0.3 * dx, r - 0.3 * dy),
                    arrowprops={"arrowstyle": "->", "color": "w", "lw": 1.3})
        ax.text(c, r + 0.36, f"{V[s]:.2f}", ha="center", va="center", color="w", fontsize=5.5)
    ax.set_xticks(range(cols))
    ax.set_yticks(range(rows))
    ax.set_xlabel("column")
    ax.set_ylabel("row")
    ax.set_title("tdrl/GridWorld-v0: V*(s) and the greedy policy (Q-iteration, γ = 0.9)", fontsize=11)
    fig.colorbar(im, ax=ax, fraction=0.03, label="V*(s) = max_a Q*(s, a)")
    fig.tight_layout()
    fig.savefig(IMG / "gridworld_values.png", dpi=110)
    plt.close(fig)


def ga_ddpg_rows() -> None:
    rows = [("ga_ddpg/offline_bc", "offline BC"),
            ("ga_ddpg/bc_dagger_goal_aux_1", "BC + DAgger + actor goal head"),
            ("ga_ddpg/actor_aux_1", "GA-DDPG + actor goal head"), ("ga_ddpg/lam_0.02", "GA-DDPG, λ = 0.02"),
            ("ga_ddpg/preset", "GA-DDPG, λ = 0.005 (preset)"), ("ga_ddpg/bc_dagger", "BC + DAgger")]
    fig, ax = plt.subplots(figsize=(7.2, 3.4))
    for i, (rid, _) in enumerate(rows):
        r = record(rid)
        per = r["extra"]["per_seed"]
        ax.scatter(per, [i] * len(per), color="C0", s=18, alpha=0.6, zorder=3)
        ax.errorbar(r["value"], i, xerr=r["se"], fmt="D", color="C3", ms=6, capsize=3, zorder=4)
    ax.set_yticks(range(len(rows)), [label for _, label in rows])
    ax.set_xlabel("held-out test success (%), 200 episodes per seed")
    ax.set_title("GA-DDPG and baselines: seeds (dots), mean ± s.e. (red)", fontsize=10)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(IMG / "ga_ddpg_rows.png", dpi=110)
    plt.close(fig)


def policy_grasp(split: str = "test", seed: int = 0, n_frames: int = 6) -> None:
    """The shipped GA-DDPG policy on one held-out episode: the frames `tdrl eval --video` records."""
    import gymnasium as gym

    import tdrl

    _, cfg, policy = tdrl.load(ROOT / "pretrained" / "ga_ddpg")
    env = gym.make(cfg.env, **{**cfg.env_kwargs, "split": split}, render_mode="rgb_array")
    for episode_seed in range(seed, seed + 10):  # the first successful episode (the policy fails 7.5 %)
        obs, _ = env.reset(seed=episode_seed)
        frames, done, info = [env.render()], False, {}
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            frames.append(env.render())
            done = terminated or truncated
        if info.get("success"):
            break
    picks = [round(i * (len(frames) - 1) / (n_frames - 1)) for i in range(n_frames)]
    fig, axes = plt.subplots(1, n_frames, figsize=(2.6 * n_frames, 2.5))
    for ax, k in zip(axes, picks, strict=True):
        ax.imshow(frames[k])
        ax.set_axis_off()
        last = k == len(frames) - 1
        ax.set_title("after the lift" if last else f"step {k}", fontsize=10)
    outcome = "lifted" if info.get("success") else "not lifted"
    fig.suptitle(f"pretrained/ga_ddpg on held-out object {info.get('object')} ({outcome}, "
                 f"{len(frames) - 1} steps)", fontsize=11)
    fig.tight_layout()
    fig.savefig(IMG / "ga_ddpg_grasp.png", dpi=90)
    plt.close(fig)


def main() -> None:
    IMG.mkdir(parents=True, exist_ok=True)
    policy_grasp()
    gridworld()
    seed_curves("dqn/cartpole_preset_solved", "dqn_cartpole_curves.png",
                "DQN on CartPole-v1 (preset): greedy evaluation every 5k steps",
                "evaluation return (10 episodes)", target=500, target_label="maximum 500")
    seed_curves("offpolicy/sac_halfcheetah_100k", "sac_halfcheetah_curves.png",
                "SAC on HalfCheetah-v5 (preset)", "evaluation return (10 episodes)")
    seed_curves("offpolicy/pendulum_return_td3", "td3_pendulum_curves.png",
                "TD3 on Pendulum-v1 (preset)", "evaluation return (10 episodes)",
                target=-200, target_label="−200")
    ga_ddpg_rows()
    print(f"wrote pictures into {IMG.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
