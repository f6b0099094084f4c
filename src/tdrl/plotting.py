"""Pictures a person wants: learning curves over seeds, and tabular values with the policy."""

from __future__ import annotations

import csv
import textwrap
from collections import defaultdict
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: files, never windows
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm

from tdrl.envs.model import Transitions
from tdrl.errors import UserError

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
    """One line per experiment (runs whose configs agree in every field but the seed), its
    seeds shaded as mean ± std; see `draw_learning_curves`."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    draw_learning_curves(ax, run_dirs, metric)
    return save_figure(fig, out)


def save_figure(fig: Any, out: str | Path) -> Path:
    """Lay out, write (creating the folder) and close a figure; returns the path."""
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def draw_learning_curves(ax: Any, run_dirs: list[Path], metric: str | None = None) -> str:
    """Draw the curves on `ax`; return the metric drawn.

    Runs are grouped by their full resolved config minus the seed, so runs that differ in any
    other field (env_kwargs included) are never averaged; the legend names the fields that tell
    groups apart, says when a group's runs repeat a seed, and says where a curve stops because
    its shortest run does (the mean is only taken over steps every run reached).
    """
    from tdrl.experiments.grouping import group_runs

    chosen = metric
    for group in group_runs(run_dirs):
        curves = []
        for run_dir in group.run_dirs:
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
            if keep.any():
                curves.append((data["step"][keep], data[chosen][keep]))
        if not curves:
            continue
        label = group.label()
        if len(curves) == 1:
            marker = "o" if len(curves[0][0]) < 20 else None  # a lone final eval stays visible
            ax.plot(*curves[0], label=f"{label} (seed {group.seeds[0]})", marker=marker)
            continue
        start, end = max(c[0][0] for c in curves), min(c[0][-1] for c in curves)
        grid = np.linspace(start, end, 200)
        ys = np.stack([np.interp(grid, x, y) for x, y in curves])
        mean, std = ys.mean(0), ys.std(0)
        label += f" ({group.seeds_text()}, mean ± std)"
        if max(c[0][-1] for c in curves) > end:
            label += f", to step {end:.0f} where its shortest run ends"
        (line,) = ax.plot(grid, mean, label=label, marker="o" if len(grid) < 2 else None)
        ax.fill_between(grid, mean - std, mean + std, color=line.get_color(), alpha=0.25)
    ax.set_xlabel("step")
    ax.set_ylabel(chosen)
    if chosen and "residual" in chosen:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return str(chosen)


def goal_cells(P: Transitions | np.ndarray, r: np.ndarray, terminal: np.ndarray) -> np.ndarray:
    """Terminal states that pay on entry (a goal, not a hole): every (s, a) that can enter one
    has r(s, a) > 0. Exact for deterministic moves; with slip, a hole is also entered from cells
    that cannot reach the goal, and those pay nothing. P is a model's successor lists (a dense
    (S, A, S') array is converted)."""
    if isinstance(P, np.ndarray):
        P = Transitions.from_dense(P)
    enters = (P.prob > 0) & ~terminal[None, :, None]  # (K, S, A): non-terminal s, a reaches s'_k
    reached = np.bincount(P.next_state[enters], minlength=P.n_next) > 0
    unpaid = np.bincount(P.next_state[enters & (r[None] <= 0)], minlength=P.n_next) > 0
    return terminal & reached & ~unpaid


def _terminal_label(s: int, goal: np.ndarray | None) -> str:
    return "goal" if goal is not None and goal[s] else "end"


FULL_PICTURE_SIDE = 32  # larger grids: heat map, arrows on a sub-grid, no numbers


def plot_values_and_policy(values: np.ndarray, policy: np.ndarray, shape: tuple[int, int],
                           terminal: np.ndarray, out: Path, title: str,
                           goal: np.ndarray | None = None, tied: np.ndarray | None = None
                           ) -> Path:
    """V* as a heat map with the greedy action drawn as an arrow in every non-terminal cell;
    terminal cells read "goal" where `goal` marks them (see `goal_cells`), else "end".

    A grid with a side over FULL_PICTURE_SIDE cells is drawn at a fixed size instead: every
    value in the heat map (log scale when positive values span many decades), the policy only
    at every k-th cell (one quiver call), no arrow where `tied` says all actions are worth the
    same (far from the goal, where V* fell below the tolerance), and no numbers, so that a
    1000 × 1000 grid is one picture of a few seconds, not 10⁶ arrows; the title says which
    cells carry arrows."""
    if max(shape) > FULL_PICTURE_SIDE:
        return _plot_large_grid(values, policy, shape, terminal, out, title, tied)
    v = np.ma.masked_array(values.reshape(shape), mask=terminal.reshape(shape))
    width = max(4.5, 1.6 + 0.7 * shape[1])  # a 4-column grid still has room for its title
    fig, ax = plt.subplots(figsize=(width, 1.4 + 0.7 * shape[0]))
    # terminal cells in grey: the episode has ended there, there is no value to show
    cmap = plt.get_cmap("viridis").with_extremes(bad="#444444")
    im = ax.imshow(v, cmap=cmap)
    dx = {0: (-1, 0), 1: (0, 1), 2: (1, 0), 3: (0, -1)}  # image coords: y grows downwards
    for s in range(values.size):
        r, c = divmod(s, shape[1])
        if terminal[s]:
            ax.text(c, r, _terminal_label(s, goal), ha="center", va="center", color="w",
                    fontsize=8)
            continue
        ux, uy = dx[int(policy[s])]
        ax.annotate("", xy=(c + 0.3 * ux, r + 0.3 * uy), xytext=(c - 0.3 * ux, r - 0.3 * uy),
                    arrowprops={"arrowstyle": "->", "color": "w", "lw": 1.5})
        ax.text(c, r + 0.38, f"{values[s]:.2f}", ha="center", va="center", color="w", fontsize=6)
    ax.set_xticks(range(shape[1]))
    ax.set_yticks(range(shape[0]))
    ax.set_xlabel("column")
    ax.set_ylabel("row")
    # wrapped to the figure's width (≈ 9 characters per inch at the default size) so that a
    # narrow grid's title is not cut off at the edges
    ax.set_title("\n".join(textwrap.wrap(title, width=int(7 * width))), fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.03, label="V*(s) = max_a Q*(s, a)")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)


def _plot_large_grid(values: np.ndarray, policy: np.ndarray, shape: tuple[int, int],
                     terminal: np.ndarray, out: Path, title: str,
                     tied: np.ndarray | None) -> Path:
    n_rows, n_cols = shape
    stride = -(-max(shape) // FULL_PICTURE_SIDE)  # ceil: at most FULL_PICTURE_SIDE arrows a side
    v = np.ma.masked_array(values.reshape(shape), mask=terminal.reshape(shape))
    width = 8.0
    fig, ax = plt.subplots(figsize=(width, float(np.clip(8.0 * n_rows / n_cols, 3.0, 12.0))))
    cmap = plt.get_cmap("viridis").with_extremes(bad="#444444")
    shown = values[~terminal]
    positive = shown[shown > 0]
    # V* = γ^d spans many decades on a large grid: a linear scale would light one corner only
    log = len(positive) > 0 and shown.min() >= 0 and positive.max() > 1e3 * positive.min()
    if log:  # V* = 0 (never reached within tol) drawn in the lowest colour, not as "no value"
        v = np.ma.masked_array(np.maximum(v, positive.min()), mask=v.mask)
    im = ax.imshow(v, cmap=cmap, interpolation="nearest",
                   norm=LogNorm(vmin=positive.min(), vmax=positive.max()) if log else None)
    rows, cols = np.mgrid[stride // 2:n_rows:stride, stride // 2:n_cols:stride]
    s = (rows * n_cols + cols).ravel()
    s = s[~terminal[s] if tied is None else ~terminal[s] & ~tied[s]]
    # screen directions (quiver's y points up even though the image's row axis points down)
    u = np.array([-1.0, 0.0, 1.0, 0.0])[policy[s]]
    w = np.array([0.0, -1.0, 0.0, 1.0])[policy[s]]
    ax.quiver(s % n_cols, s // n_cols, u, w, color="w", pivot="mid", scale=1.4 * FULL_PICTURE_SIDE,
              width=0.003)
    ends = np.flatnonzero(terminal)
    if 0 < len(ends) <= 100:  # a one-cell goal is invisible among 10⁶ cells: ring it
        ax.scatter(ends % n_cols, ends // n_cols, s=60, facecolors="none", edgecolors="r",
                   label="terminal")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("column")
    ax.set_ylabel("row")
    notes = [f"arrows every {stride} cells"] if stride > 1 else []
    if tied is not None and tied[~terminal].any():
        notes.append("none where all actions tie")
    note = f"({'; '.join(notes)})" if notes else ""
    ax.set_title("\n".join(textwrap.wrap(f"{title} {note}".strip(), width=int(7 * width))),
                 fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.03,
                 label="V*(s) = max_a Q*(s, a)" + (", log scale" if log else ""))
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)


def grid_table(values: np.ndarray, policy: np.ndarray, shape: tuple[int, int],
               terminal: np.ndarray, goal: np.ndarray | None = None) -> str:
    """Values and arrows side by side, one grid row per line, for the terminal."""
    lines = []
    for r in range(shape[0]):
        cells = [r * shape[1] + c for c in range(shape[1])]
        vals = " ".join(f"{_terminal_label(s, goal):>5s}" if terminal[s] else f"{values[s]:5.3f}"[:5]
                        for s in cells)
        arrows = " ".join("●" if terminal[s] else ARROWS[int(policy[s])] for s in cells)
        lines.append(f"{vals}   {arrows}")
    return "\n".join(lines)
