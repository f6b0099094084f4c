"""Checkpoints: round trip, atomic writes, and refusal of tampered or broken files."""

from __future__ import annotations

import errno
import os
import pickle
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from tdrl import checkpoint
from tdrl.errors import CheckpointError, UserError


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


def _overwrite_middle(path: Path, n: int = 64) -> None:
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + n] = bytes(255 - b for b in data[middle:middle + n])
    path.write_bytes(bytes(data))


def test_bytes_overwritten_mid_checkpoint_are_refused(tmp_path: Path):
    # Adam-moment-sized tensors: the overwritten bytes land inside tensor data, where
    # torch.load alone would read garbage numbers without a word
    state = {"m": torch.zeros(4096), "v": torch.ones(4096)}
    path = checkpoint.save(tmp_path / "step_0000000010.pt", "sac", 10, state, {})
    assert torch.load(path, weights_only=True)["step"] == 10  # still an ordinary torch archive
    _overwrite_middle(path)
    with pytest.raises(CheckpointError, match=r"'.*step_0000000010.pt' is corrupt \(its SHA-256"):
        checkpoint.load(path)


def test_a_changed_digest_is_refused_and_a_missing_one_accepted(tmp_path: Path):
    path = checkpoint.save(tmp_path / "step_0000000001.pt", "dqn", 1, {"w": torch.ones(3)}, {})
    data = path.read_bytes()
    assert data[-64 - len(b"tdrl-sha256:"):].startswith(b"tdrl-sha256:")
    path.write_bytes(data[:-1] + (b"0" if data[-1:] != b"0" else b"1"))
    with pytest.raises(CheckpointError, match="SHA-256 does not match"):
        checkpoint.load(path)
    # written before digests existed: a plain torch.save archive still loads
    legacy = tmp_path / "step_0000000002.pt"
    torch.save({"format": checkpoint.FORMAT, "version": checkpoint.VERSION, "algo": "dqn",
                "step": 2, "config": {}, "state": {"w": torch.ones(3)}}, legacy)
    assert checkpoint.load(legacy)["step"] == 2


def test_the_shipped_pretrained_checkpoint_loads_without_a_digest():
    root = Path(__file__).resolve().parents[1] / "pretrained" / "ga_ddpg" / "checkpoints"
    files = sorted(root.glob("step_*.pt"))
    if not files:
        pytest.skip("no pretrained checkpoint in this checkout")
    before = files[-1].read_bytes()
    assert checkpoint.load(files[-1], algo="ga_ddpg")["step"] > 0
    assert files[-1].read_bytes() == before  # verified, never rewritten


def test_a_legacy_checkpoint_with_damaged_tensor_data_fails_its_crc(tmp_path: Path):
    legacy = tmp_path / "step_0000000003.pt"
    torch.save({"format": checkpoint.FORMAT, "version": checkpoint.VERSION, "algo": "dqn",
                "step": 3, "config": {}, "state": {"w": torch.zeros(8192)}}, legacy)
    _overwrite_middle(legacy)
    with pytest.raises(CheckpointError, match="corrupt"):
        checkpoint.load(legacy)


def test_latest_good_checkpoint_skips_damaged_newer_ones(tmp_path: Path):
    paths = [checkpoint.save(checkpoint.checkpoint_path(tmp_path, s), "dqn", s,
                             {"w": torch.full((2048,), float(s))}, {}) for s in (10, 20, 30)]
    assert checkpoint.latest_good_checkpoint(tmp_path) == (paths[-1], [])
    _overwrite_middle(paths[2])
    paths[1].write_bytes(paths[1].read_bytes()[:100])  # cut off
    good, skipped = checkpoint.latest_good_checkpoint(tmp_path)
    assert good == paths[0]
    assert [p for p, _ in skipped] == [paths[2], paths[1]]
    line = checkpoint.skipped_warning(skipped, good)
    assert "\n" not in line and paths[2].name in line and str(good) in line
    for p in paths[:1]:
        _overwrite_middle(p)
    assert checkpoint.latest_good_checkpoint(tmp_path)[0] is None


def test_stale_temp_files_are_removed(tmp_path: Path):
    path = checkpoint.save(tmp_path / "step_0000000001.pt", "dqn", 1, {}, {})
    stale = tmp_path / "step_0000000002.pt.k3j4h5.tmp"
    stale.write_bytes(b"half a checkpoint")
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    killed = tmp_path / f"step_0000000003.pt.{dead}.a1b2c3.tmp"  # its writer has exited
    killed.write_bytes(b"half a checkpoint")
    # a write under way in a process that still runs (here: this one) is left alone
    in_flight = tmp_path / f"step_0000000004.pt.{os.getpid()}.d4e5f6.tmp"
    in_flight.write_bytes(b"being written")
    assert sorted(checkpoint.clean_stale_temp(tmp_path)) == sorted([stale, killed])
    assert not stale.exists() and not killed.exists() and path.exists() and in_flight.exists()


def test_a_checkpoint_missing_its_entries_is_one_line(tmp_path: Path):
    path = tmp_path / "step_0000000001.pt"
    torch.save({"format": checkpoint.FORMAT, "version": checkpoint.VERSION, "algo": "dqn"}, path)
    with pytest.raises(CheckpointError, match="lacks its 'step' entry"):
        checkpoint.load(path)


def test_file_size_limit_is_named_like_a_full_disk(tmp_path: Path, monkeypatch):
    def efbig(payload, f):
        raise OSError(errno.EFBIG, "File too large")

    monkeypatch.setattr(torch, "save", efbig)
    with pytest.raises(CheckpointError, match=r"file size limit \(ulimit -f\)"):
        checkpoint.save(tmp_path / "checkpoints" / "step_0000000001.pt", "dqn", 1, {}, {})


def test_ensure_writable_is_one_line_for_a_read_only_run_dir(tmp_path: Path, monkeypatch):
    checkpoint.ensure_writable(tmp_path / "run")  # creates run/ and run/checkpoints/
    assert (tmp_path / "run" / "checkpoints").is_dir()
    assert not list((tmp_path / "run").rglob("*.tmp"))  # the probe is gone again
    # root passes every permission check, so the refusal is simulated the way the OS reports it
    monkeypatch.setattr(checkpoint.os, "access", lambda path, mode: False)
    with pytest.raises(UserError, match=r"run dir '.*run' is not writable .*chmod u\+w"):
        checkpoint.ensure_writable(tmp_path / "run")
