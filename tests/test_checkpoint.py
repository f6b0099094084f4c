"""Checkpoints: round trip, atomic writes, and refusal of tampered or broken files."""

from __future__ import annotations

import errno
import os
import pickle
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from tdrl import checkpoint
from tdrl.errors import CheckpointError


def test_round_trip_keeps_tensors_arrays_and_rng_state(tmp_path: Path):
    rng = np.random.default_rng(5)
    state = {"Q": np.arange(6.0).reshape(2, 3), "w": torch.randn(3), "episode": 7,
             "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "hist": [0.5, 0.25]}
    path = checkpoint.save(tmp_path / "step_0000000010.pt", "q_learning", 10, state, {"gamma": 0.9})
    payload = checkpoint.load(path, algo="q_learning")
    assert payload["step"] == 10 and payload["config"] == {"gamma": 0.9}
    assert np.array_equal(payload["state"]["Q"].numpy(), state["Q"])
    assert torch.equal(payload["state"]["w"], state["w"])
    restored = np.random.default_rng(0)
    restored.bit_generator.state = payload["state"]["rng"]
    assert restored.random() == rng.random()
    assert not list(tmp_path.glob("*.tmp"))  # the temporary file was renamed, not left behind
    # the permissions of any new file (not mkstemp's owner-only 0o600)
    assert path.stat().st_mode & 0o777 == checkpoint.umask_mode()


class _Exploit:
    def __reduce__(self):
        return (os.system, ("touch pwned",))


def test_tampered_checkpoint_is_refused_without_running_code(tmp_path: Path):
    path = tmp_path / "step_0000000001.pt"
    torch.save({"format": checkpoint.FORMAT, "version": 1, "state": _Exploit()}, path)
    with pytest.raises(CheckpointError, match="refused"):
        checkpoint.load(path)
    assert not (tmp_path / "pwned").exists() and not Path("pwned").exists()


def test_plain_pickle_file_is_refused(tmp_path: Path):
    path = tmp_path / "evil.pt"
    path.write_bytes(pickle.dumps(_Exploit()))
    with pytest.raises(CheckpointError):
        checkpoint.load(path)
    assert not Path("pwned").exists()


def test_truncated_checkpoint_gets_a_clear_error(tmp_path: Path):
    path = checkpoint.save(tmp_path / "step_0000000005.pt", "q_iteration", 5, {"Q": np.ones(4)}, {})
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        checkpoint.load(path)


def test_missing_and_foreign_checkpoints(tmp_path: Path):
    with pytest.raises(CheckpointError, match="does not exist"):
        checkpoint.load(tmp_path / "nope.pt")
    torch.save({"weights": torch.ones(2)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a tdrl checkpoint"):
        checkpoint.load(tmp_path / "other.pt")
    path = checkpoint.save(tmp_path / "step_0000000001.pt", "dqn", 1, {}, {})
    with pytest.raises(CheckpointError, match="belongs to algorithm 'dqn'"):
        checkpoint.load(path, algo="sac")


def test_failed_write_leaves_previous_checkpoint_intact(tmp_path: Path, monkeypatch):
    path = checkpoint.save(tmp_path / "step_0000000001.pt", "q_learning", 1, {"x": 1}, {})

    def crash(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(OSError):
        checkpoint.save(path, "q_learning", 2, {"x": 2}, {})
    monkeypatch.undo()
    assert checkpoint.load(path)["state"]["x"] == 1
    assert not list(tmp_path.glob("*.tmp"))


def test_full_disk_gets_a_one_line_error_and_keeps_the_previous_checkpoint(tmp_path: Path,
                                                                          monkeypatch):
    folder = tmp_path / "run" / "checkpoints"
    path = checkpoint.save(folder / "step_0000000001.pt", "q_learning", 1, {"x": 1}, {})
    free = {"bytes": 0}

    def write_then_fail(payload, f):
        f.write(b"partial")  # what torch's zip writer does before ENOSPC surfaces
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 1 vs 0")

    def usage(_folder):
        return SimpleNamespace(total=10**9, used=10**9 - free["bytes"], free=free["bytes"])

    monkeypatch.setattr(torch, "save", write_then_fail)
    monkeypatch.setattr(checkpoint.shutil, "disk_usage", usage)
    with pytest.raises(CheckpointError, match=r"no space left.*--resume .*run"):
        checkpoint.save(folder / "step_0000000002.pt", "q_learning", 2, {"x": 2}, {})
    # the kernel's own ENOSPC, whatever the free space then reads
    free["bytes"] = 10**9

    def enospc(payload, f):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", enospc)
    with pytest.raises(CheckpointError, match="no space left"):
        checkpoint.save(folder / "step_0000000002.pt", "q_learning", 2, {"x": 2}, {})
    # with space left the same RuntimeError is a bug, not the disk: it is not disguised
    monkeypatch.setattr(torch, "save", write_then_fail)
    with pytest.raises(RuntimeError, match="unexpected pos"):
        checkpoint.save(folder / "step_0000000002.pt", "q_learning", 2, {"x": 2}, {})
    # with no checkpoint yet there is nothing to resume
    monkeypatch.setattr(torch, "save", enospc)
    with pytest.raises(CheckpointError, match=r"then start again$"):
        checkpoint.save(tmp_path / "other" / "checkpoints" / "step_0000000001.pt", "q_learning",
                        1, {"x": 1}, {})
    monkeypatch.undo()
    assert [p.name for p in folder.iterdir()] == ["step_0000000001.pt"]  # no temp file left
    assert checkpoint.load(path)["state"]["x"] == 1


def test_latest_checkpoint_orders_by_step(tmp_path: Path):
    for step in (5, 100, 20):
        checkpoint.save(checkpoint.checkpoint_path(tmp_path, step), "q_learning", step, {}, {})
    assert checkpoint.latest_checkpoint(tmp_path).name == "step_0000000100.pt"
