"""Run directories: reproducibility, resume after a kill, and what a run dir holds."""

from __future__ import annotations

import csv
import errno
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

import tdrl
from tdrl.errors import UserError
from tdrl.logger import Progress


def metric_rows(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "metrics.csv").open() as f:
        return [{k: v for k, v in row.items() if k != "wall_time" and not k.startswith("charts/")}
                for row in csv.DictReader(f)]


SLIPPERY = {"env": "tdrl/GridWorld-v0", "env_kwargs": {"slip": 0.2, "random_start": True},
            "total_steps": 6_000, "log_every": 250, "checkpoint_every": 1_000, "progress": False,
            "verbose": False}


def test_same_seed_gives_identical_metrics():
    a = tdrl.train("q_learning", seed=4, run_dir="a", **SLIPPERY)
    b = tdrl.train("q_learning", seed=4, run_dir="b", **SLIPPERY)
    c = tdrl.train("q_learning", seed=5, run_dir="c", **SLIPPERY)
    assert metric_rows(a.run_dir) == metric_rows(b.run_dir)
    assert metric_rows(a.run_dir) != metric_rows(c.run_dir)
    assert np.array_equal(np.load("a/q_table.npy"), np.load("b/q_table.npy"))


def test_killed_run_resumes_to_the_same_result(monkeypatch):
    full = tdrl.train("q_learning", seed=7, run_dir="full", **SLIPPERY)

    original = Progress.update

    def killed_at_3500(self, step, **info):
        if step >= 3_500:
            raise KeyboardInterrupt
        original(self, step, **info)

    monkeypatch.setattr(Progress, "update", killed_at_3500)
    with pytest.raises(UserError, match="tdrl train --resume killed"):
        tdrl.train("q_learning", seed=7, run_dir="killed", **SLIPPERY)
    monkeypatch.setattr(Progress, "update", original)
    steps = [int(r["step"]) for r in metric_rows(Path("killed"))]
    assert max(steps) >= 3_250  # rows logged after the last checkpoint exist before resuming...

    resumed = tdrl.train(resume="killed", progress=False, verbose=False)
    assert metric_rows(resumed.run_dir) == metric_rows(full.run_dir)  # ...and are replayed exactly
    assert np.array_equal(np.load("killed/q_table.npy"), np.load("full/q_table.npy"))


def test_full_disk_while_logging_is_a_one_line_error_and_the_run_resumes(monkeypatch):
    full = tdrl.train("q_learning", seed=7, run_dir="full", **SLIPPERY)
    original = Progress.update

    def disk_full_at_3500(self, step, **info):
        if step >= 3_500:
            raise OSError(errno.ENOSPC, "No space left on device", "metrics.csv")
        original(self, step, **info)

    monkeypatch.setattr(Progress, "update", disk_full_at_3500)
    with pytest.raises(UserError, match=r"'metrics.csv': no space left .*--resume nospace"):
        tdrl.train("q_learning", seed=7, run_dir="nospace", **SLIPPERY)
    monkeypatch.setattr(Progress, "update", original)
    resumed = tdrl.train(resume="nospace", progress=False, verbose=False)
    assert metric_rows(resumed.run_dir) == metric_rows(full.run_dir)


def test_run_dir_holds_config_metrics_events_checkpoints():
    result = tdrl.train("q_learning", seed=1, total_steps=2_000, progress=False, verbose=False)
    run_dir = result.run_dir
    assert run_dir.parent.name == "runs" and run_dir.name.startswith("q_learning-tdrl-GridWorld-v0-s1-")
    saved = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert saved["algo"] == "q_learning" and saved["total_steps"] == 2_000
    assert saved["env_kwargs"] == {"random_start": True}  # from the preset, resolved in full
    assert list(run_dir.glob("events.out.tfevents.*"))
    assert list((run_dir / "checkpoints").glob("step_*.pt"))
    header = (run_dir / "metrics.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["step", "wall_time"] and "train/episode_return" in header
    # rerunning from the saved config reproduces the run
    again = tdrl.train("q_learning", config=run_dir / "config.yaml", run_dir="again",
                       progress=False, verbose=False)
    assert metric_rows(again.run_dir) == metric_rows(run_dir)


def test_python_api_evaluate_and_load():
    result = tdrl.train("q_iteration", progress=False, verbose=False)
    spec, _cfg, policy = tdrl.load(result.run_dir)
    assert spec.name == "q_iteration" and policy(0) in (1, 2)  # down or right from the corner
    metrics = tdrl.evaluate(result.run_dir, episodes=3)
    assert metrics["return_mean"] == 1.0 and metrics["episodes"] == 3


def test_progress_past_its_total_shows_no_wrapped_eta(capsys):
    progress = Progress(100, "online", interactive=False, every_s=0.0)
    time.sleep(0.01)
    progress.update(103)  # episodes end past the step budget
    err = capsys.readouterr().err
    assert "ETA 00:00:00" in err and "23:59" not in err


def test_progress_plain_lines_when_not_a_terminal(capsys):
    progress = Progress(100, "demo", interactive=False, every_s=0.0)
    progress.update(50, ret=0.5)
    progress.update(100, ret=1.0)
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("[demo] 50/100 (50%)") and "steps/s" in err[0] and "ret 0.5" in err[0]
