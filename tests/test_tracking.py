"""--track wandb: every logged row also goes to a W&B run, offline, inside the run dir; a resume
continues the same W&B run."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import tdrl
from tdrl.errors import UserError

wandb = pytest.importorskip("wandb")


def test_wandb_offline_run_in_the_run_dir_resumes_the_same_run(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("WANDB_MODE", "offline")
    kw = {"total_steps": 2_000, "log_every": 500, "eval_episodes": 0, "progress": False,
          "verbose": False}
    first = tdrl.train("q_learning", "tdrl/GridWorld-v0", run_dir=tmp_path / "r", track="wandb",
                       **kw)
    runs = sorted((first.run_dir / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and list(runs[0].glob("*.wandb"))
    run_id = _run_id(runs[0].name)
    tdrl.train(resume=first.run_dir, total_steps=3_000, progress=False, verbose=False,
               track="wandb")
    ids = {_run_id(p.name) for p in (first.run_dir / "wandb").glob("offline-run-*")}
    assert ids == {run_id}  # the resume wrote to the same W&B run


def _run_id(folder: str) -> str:
    """The W&B run id of an offline run folder, offline-run-<date>_<time>-<id>; W&B appends
    -<n> when a resume starts within the same second as the folder it would reuse."""
    match = re.fullmatch(r"offline-run-\d{8}_\d{6}-([0-9a-z]+)(?:-\d+)?", folder)
    assert match, folder
    return match.group(1)


def test_an_unknown_tracker_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="--track takes one of none, wandb"):
        tdrl.train("q_learning", "tdrl/GridWorld-v0", run_dir=tmp_path / "x", total_steps=10,
                   track="mlflow", progress=False, verbose=False)
    assert not (tmp_path / "x").exists()
