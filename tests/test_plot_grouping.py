"""`tdrl plot` groups runs by their full resolved config minus the seed, and says what it drew."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest
import yaml

from tdrl.experiments.grouping import group_runs
from tdrl.plotting import draw_learning_curves, plot_learning_curves


def fake_run(root: Path, name: str, seed: int, steps: list[int], values: list[float],
             **config: object) -> Path:
    run = root / name
    run.mkdir(parents=True)
    cfg = {"algo": "sac", "env": "Pendulum-v1", "env_kwargs": {}, "seed": seed, "lr": 0.001, **config}
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    rows = ["step,wall_time,eval/return_mean"] + [f"{s},0.1,{v}" for s, v in zip(steps, values, strict=True)]
    (run / "metrics.csv").write_text("\n".join(rows) + "\n")
    return run


def legend_texts(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_runs_that_differ_in_env_kwargs_are_not_averaged(tmp_path: Path) -> None:
    a = fake_run(tmp_path, "a", 0, [0, 10], [1.0, 2.0], env_kwargs={"g": 9.8})
    b = fake_run(tmp_path, "b", 1, [0, 10], [5.0, 6.0], env_kwargs={"g": 9.8})
    c = fake_run(tmp_path, "c", 0, [0, 10], [100.0, 200.0], env_kwargs={"g": 3.7})
    groups = group_runs([a, b, c])
    assert [g.run_dirs for g in groups] == [[a, b], [c]]
    assert [g.differs for g in groups] == [{"env_kwargs": {"g": 9.8}}, {"env_kwargs": {"g": 3.7}}]
    fig, ax = plt.subplots()
    draw_learning_curves(ax, [a, b, c])
    lines = ax.get_lines()
    assert len(lines) == 2
    np.testing.assert_allclose(lines[0].get_ydata()[[0, -1]], [3.0, 4.0])  # mean of a and b only
    np.testing.assert_allclose(lines[1].get_ydata(), [100.0, 200.0])
    texts = legend_texts(ax)
    assert "env_kwargs={g=9.8}" in texts[0] and "2 seeds" in texts[0]
    assert "env_kwargs={g=3.7}" in texts[1] and "seed 0" in texts[1]
    plt.close(fig)


def test_repeated_seed_is_not_called_n_seeds(tmp_path: Path) -> None:
    runs = [fake_run(tmp_path, f"r{i}", 0, [0, 10], [i, i + 1.0]) for i in range(3)]
    fig, ax = plt.subplots()
    draw_learning_curves(ax, runs)
    (text,) = legend_texts(ax)
    assert "3 runs of seed 0" in text and "3 seeds" not in text
    plt.close(fig)


def test_band_has_its_own_line_colour(tmp_path: Path) -> None:
    runs = [fake_run(tmp_path, f"x{s}", s, [0, 10], [s, s + 1.0], lr=0.001) for s in range(2)]
    runs += [fake_run(tmp_path, f"y{s}", s, [0, 10], [s + 5, s + 6.0], lr=0.01) for s in range(2)]
    fig, ax = plt.subplots()
    draw_learning_curves(ax, runs)
    bands = ax.collections
    assert len(bands) == 2
    for line, band in zip(ax.get_lines(), bands, strict=True):
        np.testing.assert_allclose(band.get_facecolor()[0][:3], matplotlib.colors.to_rgb(line.get_color()))
    assert ax.get_lines()[0].get_color() != ax.get_lines()[1].get_color()
    plt.close(fig)


def test_cut_to_the_shortest_run_is_said(tmp_path: Path) -> None:
    short = fake_run(tmp_path, "short", 0, [0, 50], [0.0, 1.0])
    long = fake_run(tmp_path, "long", 1, [0, 50, 100], [0.0, 1.0, 2.0])
    fig, ax = plt.subplots()
    draw_learning_curves(ax, [short, long])
    (text,) = legend_texts(ax)
    assert "to step 50 where its shortest run ends" in text
    assert ax.get_lines()[0].get_xdata().max() == pytest.approx(50)
    plt.close(fig)
    # same lengths: no such note
    fig, ax = plt.subplots()
    draw_learning_curves(ax, [short, fake_run(tmp_path, "same", 2, [0, 50], [1.0, 1.0])])
    assert "shortest" not in legend_texts(ax)[0]
    plt.close(fig)


def test_plot_file_is_written(tmp_path: Path) -> None:
    runs = [fake_run(tmp_path, f"r{s}", s, [0, 10], [s, 1.0]) for s in range(2)]
    assert plot_learning_curves(runs, tmp_path / "out" / "c.png").stat().st_size > 0
