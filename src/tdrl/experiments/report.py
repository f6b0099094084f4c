"""`tdrl report DIR`: per config (env × grid point) over its seeds, numbers one can defend.

For each config: the seeds, every run's final value (its last logged value of the metric) and
best value (its maximum; its minimum for a loss, error or residual), mean ± standard error of
the finals, and the interquartile mean (IQM) of the finals with a 95% stratified bootstrap
confidence interval (Agarwal et al. 2021, through `rliable`). With exactly two configs, the
probability that a run of the first ends above a run of the second, P(X > Y), with its bootstrap
interval. The figure shows each config's learning curve as the IQM over seeds at each step with
a 95% bootstrap band, one colour per config.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tdrl.errors import UserError
from tdrl.experiments.grouping import group_runs
from tdrl.experiments.sweep import SWEEP_FILE, TRIAL_FILE, _read_json, load_spec

CURVE_POINTS = 100  # grid of the learning-curve figure
MIN_CURVE_POINTS = 5  # fewer logged values than this per run make a polyline, not a curve


def _bootstrap(scores: dict[str, Any], func: Any, reps: int, seed: int) -> tuple[dict, dict]:
    """rliable's stratified bootstrap, seeded so a report is reproducible."""
    from rliable import library as rly

    # rliable draws its resampling indices from NumPy's global RNG (np.random.choice), not from
    # random_state: seed that too, and give the caller's global state back afterwards
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():  # arch warns that RandomState is deprecated; it works
            warnings.simplefilter("ignore", FutureWarning)
            return rly.get_interval_estimates(scores, func, reps=reps,
                                              random_state=np.random.RandomState(seed))
    finally:
        np.random.set_state(saved)


@dataclass
class ConfigRuns:
    """The runs of one config: same env and grid point, different seeds."""

    env: str
    overrides: dict[str, Any]
    run_dirs: list[Path] = field(default_factory=list)
    seeds: list[int] = field(default_factory=list)

    @property
    def label(self) -> str:
        extra = ", ".join(f"{k}={_fmt_value(v)}" for k, v in self.overrides.items())
        return f"{self.env}, {extra}" if extra else self.env


def collect_configs(directory: Path) -> list[ConfigRuns]:
    """The configs of a sweep dir (in the sweep's order), or of any folder of run dirs."""
    directory = Path(directory)
    if (directory / SWEEP_FILE).exists():
        spec = load_spec(directory)
        configs: dict[str, ConfigRuns] = {}
        for t in spec.trials:
            for run_dir, seed in zip(t.run_dirs(directory / "runs"), t.seeds or [t.seed],
                                     strict=True):
                if not (run_dir / "metrics.csv").exists():
                    continue  # never started: it has no numbers to report
                key = json.dumps([t.env, t.overrides], sort_keys=True)
                group = configs.setdefault(key, ConfigRuns(t.env, dict(t.overrides)))
                group.run_dirs.append(run_dir)
                group.seeds.append(seed)
        return list(configs.values())
    run_dirs = sorted({p.parent for p in directory.rglob("config.yaml")
                       if (p.parent / "metrics.csv").exists()})
    if not run_dirs:
        raise UserError(f"'{directory}' holds no tdrl runs (no */config.yaml with metrics.csv); "
                        f"pass the --out DIR of a `tdrl sweep` or a folder of run dirs")
    groups = group_runs(run_dirs)
    several_algos = len({g.algo for g in groups}) > 1
    out = []
    for g in groups:
        overrides = {k: v for k, v in g.differs.items() if k != "env"}
        if several_algos:
            overrides = {"algo": g.algo, **overrides}
        out.append(ConfigRuns(g.env, overrides, list(g.run_dirs), list(g.seeds)))
    return out


def _curve(run_dir: Path, metric: str) -> tuple[np.ndarray, np.ndarray]:
    from tdrl.plotting import read_metrics

    data = read_metrics(run_dir)
    if metric not in data:
        return np.zeros(0), np.zeros(0)
    keep = ~np.isnan(data[metric])
    return data["step"][keep], data[metric][keep]


def choose_metric(configs: list[ConfigRuns], metric: str | None) -> str:
    from tdrl.plotting import PREFERRED_METRICS, read_metrics

    columns: set[str] = set()
    for c in configs:
        for r in c.run_dirs:
            columns |= {k for k, v in read_metrics(r).items() if not np.isnan(v).all()}
    if metric is not None:
        if metric not in columns:
            available = ", ".join(sorted(columns - {"step", "wall_time"}))
            raise UserError(f"no run logged '{metric}'; pass --metric with one of: {available}")
        return metric
    chosen = next((m for m in PREFERRED_METRICS if m in columns), None)
    if chosen is None:
        raise UserError(f"the runs logged none of {', '.join(PREFERRED_METRICS)}; pick one with --metric")
    return chosen


def curve_metric_for(configs: list[ConfigRuns], metric: str) -> str:
    """`metric`, unless its runs logged it too rarely to draw a curve (e.g. an evaluation only
    every 5000 steps) and train/episode_return is there to draw instead."""
    fewest = min((len(_curve(r, metric)[0]) for c in configs for r in c.run_dirs), default=0)
    if fewest >= MIN_CURVE_POINTS:
        return metric
    fallback = "train/episode_return"
    if all(len(_curve(r, fallback)[0]) >= MIN_CURVE_POINTS for c in configs for r in c.run_dirs):
        return fallback
    return metric


def lower_is_better(metric: str) -> bool:
    """Losses, errors and residuals: their best value is their minimum."""
    return any(word in metric for word in ("loss", "error", "residual"))


def _iqm_ci(scores: np.ndarray, reps: int, seed: int) -> tuple[float, list[float]]:
    """IQM of `scores` (runs,) and its 95% stratified bootstrap CI (one task: strata = runs)."""
    from rliable import metrics

    point, interval = _bootstrap({"x": scores[:, None]},
                                 lambda x: np.array([metrics.aggregate_iqm(x)]), reps, seed)
    return float(point["x"][0]), [float(interval["x"][0, 0]), float(interval["x"][1, 0])]


def probability_of_improvement(x: np.ndarray, y: np.ndarray, reps: int,
                               seed: int) -> tuple[float, list[float]]:
    """P(X > Y) over runs (Mann–Whitney U / (n_x n_y)) and its 95% bootstrap CI."""
    from rliable import metrics

    point, interval = _bootstrap({"p": [x[:, None], y[:, None]]},
                                 lambda a, b: np.array([metrics.probability_of_improvement(a, b)]),
                                 reps, seed)
    return float(point["p"][0]), [float(interval["p"][0, 0]), float(interval["p"][1, 0])]


def summarise(configs: list[ConfigRuns], metric: str, reps: int = 2000, seed: int = 0) -> dict[str, Any]:
    """The report as one JSON-able dict (what `tdrl report --json` prints)."""
    rows, finals_by_config = [], []
    for c in configs:
        seeds, finals, bests, missing = [], [], [], []
        for run_dir, s in zip(c.run_dirs, c.seeds, strict=True):
            _, y = _curve(run_dir, metric)
            if len(y) == 0:
                missing.append(s)
                continue
            seeds.append(s)
            finals.append(float(y[-1]))
            bests.append(float(y.min() if lower_is_better(metric) else y.max()))
        f = np.asarray(finals)
        row: dict[str, Any] = {"label": c.label, "env": c.env, "overrides": c.overrides,
                               "seeds": seeds, "seeds_without_metric": missing,
                               "final": finals, "best": bests}
        if len(f):
            iqm, ci = _iqm_ci(f, reps, seed)
            se = float(f.std(ddof=1) / math.sqrt(len(f))) if len(f) > 1 else None
            row |= {"final_mean": float(f.mean()), "final_se": se,
                    "best_mean": float(np.mean(bests)), "iqm": iqm, "iqm_ci": ci}
        else:
            row |= {"final_mean": None, "final_se": None, "best_mean": None, "iqm": None, "iqm_ci": None}
        rows.append(row)
        finals_by_config.append(f)
    out: dict[str, Any] = {"metric": metric, "configs": rows, "probability_of_improvement": None}
    if len(rows) == 2 and all(len(f) for f in finals_by_config):
        p, ci = probability_of_improvement(finals_by_config[0], finals_by_config[1], reps, seed)
        out["probability_of_improvement"] = {"x": rows[0]["label"], "y": rows[1]["label"],
                                             "p_x_beats_y": p, "ci": ci}
    return out


def plot_report(configs: list[ConfigRuns], metric: str, out: Path, reps: int = 500,
                seed: int = 0) -> Path:
    """IQM learning curve per config with a 95% stratified bootstrap band, one colour each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import scipy.stats

    from tdrl.plotting import save_figure

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for c in configs:
        curves = [cv for cv in (_curve(r, metric) for r in c.run_dirs) if len(cv[0])]
        if not curves:
            continue
        color = ax._get_lines.get_next_color()
        if len(curves) == 1 or min(len(x) for x, _ in curves) < 2:
            for x, y in curves:
                ax.plot(x, y, color=color, marker="o" if len(x) < 20 else None, alpha=0.8)
            ax.plot([], [], color=color, label=f"{c.label} ({len(curves)} runs, no band)")
            continue
        start, end = max(x[0] for x, _ in curves), min(x[-1] for x, _ in curves)
        longest = max(x[-1] for x, _ in curves)
        grid = np.linspace(start, end, CURVE_POINTS)
        ys = np.stack([np.interp(grid, x, y) for x, y in curves])  # (runs, points)
        point, interval = _bootstrap(
            {"c": ys[:, None, :]}, lambda s: scipy.stats.trim_mean(s[:, 0, :], 0.25, axis=0), reps, seed)
        label = f"{c.label} (IQM of {len(curves)} seeds, 95% CI)"
        if longest > end:  # say so instead of silently dropping the tail of the longer runs
            label += f", to step {end:.0f} where the shortest run ends"
        ax.plot(grid, point["c"], color=color, label=label)
        ax.fill_between(grid, interval["c"][0], interval["c"][1], color=color, alpha=0.2)
    ax.set_xlabel("step")
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, out)


def format_table(report: dict[str, Any]) -> str:
    best = "minimum" if lower_is_better(report["metric"]) else "maximum"
    lines = [f"metric {report['metric']}: final = each run's last logged value, best = its {best}; "
             f"IQM of the finals with a 95% stratified bootstrap CI"]
    width = max([len(r["label"]) for r in report["configs"]] + [6])
    lines.append(f"{'config':<{width}}  {'seeds':<12} {'final mean ± s.e.':>22} {'best mean':>10} "
                 f"{'IQM [95% CI]':>28}")
    for r in report["configs"]:
        seeds = _seeds_text(r["seeds"])
        if r["iqm"] is None:
            lines.append(f"{r['label']:<{width}}  {seeds:<12} {'(no values yet)':>22}")
            continue
        se = f" ± {r['final_se']:.4g}" if r["final_se"] is not None else " (1 seed)"
        lo, hi = r["iqm_ci"]
        final = f"{r['final_mean']:.4g}{se}"
        iqm = f"{r['iqm']:.4g} [{lo:.4g}, {hi:.4g}]"
        lines.append(f"{r['label']:<{width}}  {seeds:<12} {final:>22} {r['best_mean']:>10.4g} {iqm:>28}")
        if r["seeds_without_metric"]:
            lines.append(f"  (seeds {_seeds_text(r['seeds_without_metric'])} logged no value yet)")
    poi = report.get("probability_of_improvement")
    if poi:
        lo, hi = poi["ci"]
        lines.append(f"P({poi['x']} > {poi['y']}) = {poi['p_x_beats_y']:.3f} [{lo:.3f}, {hi:.3f}] "
                     f"(probability that a run of the first ends above a run of the second)")
    return "\n".join(lines)


def _seeds_text(seeds: list[int]) -> str:
    if seeds and seeds == list(range(seeds[0], seeds[0] + len(seeds))) and len(seeds) > 2:
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(map(str, seeds)) or "-"


def _fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(map(str, v)) + "]"
    return str(v)


def main(argv: list[str]) -> int:
    from tdrl.cli import Parser

    p = Parser(prog="tdrl report", description="Statistics over the seeds of each config of a "
               "sweep (or of any folder of run dirs): final, best, mean ± s.e., IQM with a 95% "
               "stratified bootstrap CI; P(X > Y) for two configs; learning curves with bands.")
    p.add_argument("dir", type=Path, help="a `tdrl sweep --out` DIR, or a folder of run dirs")
    p.add_argument("--metric", help="column of metrics.csv (default: eval/return_mean, "
                   "train/episode_return or dp/bellman_residual, whichever exists)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    p.add_argument("--out", type=Path, help="figure to write (default: DIR/report.png)")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap resamples (default 2000)")
    p.add_argument("--curve-metric", help="metric of the figure's curves (default: --metric, or "
                   f"train/episode_return where that has fewer than {MIN_CURVE_POINTS} points a run)")
    ns = p.parse_args(argv)
    if not ns.dir.is_dir():
        raise UserError(f"'{ns.dir}' is not a directory; pass the --out DIR of a `tdrl sweep`")
    if ns.reps < 100:
        raise UserError(f"--reps must be >= 100 for a 95% interval, got {ns.reps}")
    configs = collect_configs(ns.dir)
    if not configs:
        raise UserError(f"no trial of '{ns.dir}' has logged metrics yet; run or resume the sweep "
                        f"first: tdrl sweep --resume {ns.dir}")
    metric = choose_metric(configs, ns.metric)
    report = summarise(configs, metric, reps=ns.reps)
    curve_metric = ns.curve_metric or curve_metric_for(configs, metric)
    figure = plot_report(configs, curve_metric, ns.out or ns.dir / "report.png")
    report["figure"] = str(figure)
    report["curve_metric"] = curve_metric
    report["dir"] = str(ns.dir)
    report["trial_status"] = _statuses(configs)
    if ns.json:
        print(json.dumps(report))
        return 0
    print(format_table(report))
    note = "" if curve_metric == metric else f" (curves of {curve_metric}: {metric} has too few points)"
    print(f"wrote {figure}{note}")
    return 0


def _statuses(configs: list[ConfigRuns]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for c in configs:
        for r in c.run_dirs:
            # a stacked trial's trial.json is its group's, one folder up from each seed
            info = _read_json(r / TRIAL_FILE) or _read_json(r.parent / TRIAL_FILE)
            status = info.get("status", "unknown")
            counts[status] = counts.get(status, 0) + 1
    return counts

