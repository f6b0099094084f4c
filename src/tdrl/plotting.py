"""Pictures a person wants: learning curves over seeds, and tabular values with the policy."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: files, never windows
import matplotlib.pyplot as plt
import numpy as np

from tdrl.errors import UserError
from tdrl.run import read_run_config

ARROWS = "←↓→↑"  # Gymnasium toy-text action order: left, down, right, up
PREFERRED_METRICS = ("eval/return_mean", "train/episode_return", "dp/bellman_residual")


def read_metrics(run_dir: Path) -> dict[str, np.ndarray]:
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        raise UserError(f"'{run_dir}' has no metrics.csv; pass a tdrl run directory")
    columns: dict[str, list[float]] = defaultdict(list)
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            for k, v in row.items():
                columns[k].append(float(v) if v not in ("", None) else np.nan)
    return {k: np.asarray(v) for k, v in columns.items()}


def plot_learning_curves(run_dirs: list[Path], out: Path, metric: str | None = None) -> Path:
    """One line per (algo, env) group; several seeds shaded as mean ± std on a common grid."""
    groups: dict[str, list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
    chosen = metric
    for run_dir in run_dirs:
        algo, cfg = read_run_config(run_dir)
        data = read_metrics(run_dir)
        if chosen is None:
            chosen = next((m for m in PREFERRED_METRICS if m in data), None)
            if chosen is None:
                raise UserError(f"'{run_dir}' logged none of {', '.join(PREFERRED_METRICS)}; "
                                f"pick one with --metric")
        if chosen not in data:
            available = ", ".join(k for k in data if k not in ("step", "wall_time"))
            raise UserError(f"metric '{chosen}' is not in {run_dir}; available: {available}")
        keep = ~np.isnan(data[chosen])
        groups[f"{algo} on {cfg.get('env')}"].append((data["step"][keep], data[chosen][keep]))
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, curves in groups.items():
        if len(curves) == 1:
            marker = "o" if len(curves[0][0]) < 20 else None  # a lone final eval stays visible
            ax.plot(*curves[0], label=label, marker=marker)
            continue
        grid = np.linspace(max(c[0][0] for c in curves), min(c[0][-1] for c in curves), 200)
        ys = np.stack([np.interp(grid, x, y) for x, y in curves])
        mean, std = ys.mean(0), ys.std(0)
        ax.plot(grid, mean, label=f"{label} ({len(curves)} seeds)")
        ax.fill_between(grid, mean - std, mean + std, alpha=0.25)
    ax.set_xlabel("step")
    ax.set_ylabel(chosen)
    if chosen and "residual" in chosen:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_values_and_policy(values: np.ndarray, policy: np.ndarray, shape: tuple[int, int],
                           terminal: np.ndarray, out: Path, title: str) -> Path:
    """V* as a heat map with the greedy action drawn as an arrow in every non-terminal cell."""
    v = np.ma.masked_array(values.reshape(shape), mask=terminal.reshape(shape))
    fig, ax = plt.subplots(figsize=(1 + 0.7 * shape[1], 0.9 + 0.7 * shape[0]))
    # terminal cells in grey: the episode has ended there, there is no value to show
    cmap = plt.get_cmap("viridis").with_extremes(bad="#444444")
    im = ax.imshow(v, cmap=cmap)
    dx = {0: (-1, 0), 1: (0, 1), 2: (1, 0), 3: (0, -1)}  # image coords: y grows downwards
    for s in range(values.size):
        r, c = divmod(s, shape[1])
        if terminal[s]:
            ax.text(c, r, "end", ha="center", va="center", color="w", fontsize=8)
            continue
        ux, uy = dx[int(policy[s])]
        ax.annotate("", xy=(c + 0.3 * ux, r + 0.3 * uy), xytext=(c - 0.3 * ux, r - 0.3 * uy),
                    arrowprops={"arrowstyle": "->", "color": "w", "lw": 1.5})
        ax.text(c, r + 0.38, f"{values[s]:.2f}", ha="center", va="center", color="w", fontsize=6)
    ax.set_xticks(range(shape[1]))
    ax.set_yticks(range(shape[0]))
    ax.set_title(title)
    fig.colorbar(im, ax=ax, fraction=0.03, label="V*(s) = max_a Q*(s, a)")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)


def grid_table(values: np.ndarray, policy: np.ndarray, shape: tuple[int, int],
               terminal: np.ndarray) -> str:
    """Values and arrows side by side, one grid row per line, for the terminal."""
    lines = []
    for r in range(shape[0]):
        cells = [r * shape[1] + c for c in range(shape[1])]
        vals = " ".join("  end" if terminal[s] else f"{values[s]:5.3f}"[:5] for s in cells)
        arrows = " ".join("●" if terminal[s] else ARROWS[int(policy[s])] for s in cells)
        lines.append(f"{vals}   {arrows}")
    return "\n".join(lines)
