"""Checkpoints that hold data, never pickled objects.

A checkpoint is a nested dict of tensors, numbers, strings, lists and dicts, written with
`torch.save` to a temporary file in the same folder, flushed to disk, then renamed over the
target: a reader sees the old file or the new one, never half of one. Loading uses
`torch.load(weights_only=True)`, whose unpickler only rebuilds tensors and plain containers, so
a tampered file cannot run code; it is refused with a clear message instead.
NumPy arrays are stored as tensors (weights_only does not admit arrays) and restored by the
algorithm that saved them.
"""

from __future__ import annotations

import os
import pickle
import re
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tdrl.errors import DISK_FULL_ERRNOS, CheckpointError

FORMAT = "tdrl-checkpoint"
VERSION = 1
_STEP_FILE = re.compile(r"step_(\d+)\.pt$")
# a write that fails with less than this free on the checkpoint's disk failed for want of space
# (torch's zip writer reports ENOSPC as an opaque "unexpected pos" RuntimeError)
_DISK_FULL_BYTES = 16 * 2**20


def _to_storable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(value))
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: _to_storable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_storable(v) for v in value]
    return value


def save(path: Path, algo: str, step: int, state: dict[str, Any], config: dict[str, Any]) -> Path:
    """Atomically write a checkpoint for `algo` at env step `step`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "algo": algo,
        "step": int(step),
        "config": _to_storable(config),
        "state": _to_storable(state),
    }
    fd, tmp_name = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp_name, umask_mode())
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_name, path)
    except BaseException as e:
        disk_full = _disk_full(e, path.parent)
        Path(tmp_name).unlink(missing_ok=True)
        if disk_full:
            raise CheckpointError(disk_full_message(f"could not write checkpoint '{path}'",
                                                    path.parent)) from e
        raise
    return path


def disk_full_message(what: str, checkpoint_dir: Path | None = None) -> str:
    """`what` failed on a full disk: free space, then resume from the run's last checkpoint in
    `checkpoint_dir` (RUN_DIR/checkpoints), or start again when there is none (yet)."""
    in_run = (checkpoint_dir is not None and checkpoint_dir.name == "checkpoints"
              and list_checkpoints(checkpoint_dir))
    then = (f"continue the run with `tdrl train --resume {checkpoint_dir.parent}` (its last "
            f"checkpoint is intact)" if in_run else "start again")
    return f"{what}: no space left on its disk; free disk space, then {then}"


def umask_mode() -> int:
    """The permissions open() gives a new file (0o666 less the umask): mkstemp's 0o600 would
    make a run's files unreadable to the user's group, unlike every other file it writes."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _disk_full(error: BaseException, folder: Path) -> bool:
    """Did this write fail because the disk (or quota) is full? Checked before the temporary
    file is removed, while the partial write still holds the space it took."""
    if isinstance(error, OSError) and error.errno in DISK_FULL_ERRNOS:
        return True
    if not isinstance(error, (OSError, RuntimeError)):
        return False  # KeyboardInterrupt and the like are not the disk's doing
    try:
        return shutil.disk_usage(folder).free < _DISK_FULL_BYTES
    except OSError:
        return False


def load(path: Path, algo: str | None = None, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint safely; raise CheckpointError naming the problem and the fix."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint '{path}' does not exist; check the path or the run dir")
    if not zipfile.is_zipfile(path):  # torch.save writes a zip archive; a cut-off one has no index
        raise CheckpointError(
            f"checkpoint '{path}' is truncated or corrupt (not a complete torch archive); "
            f"delete it to fall back to the previous one, or pick another with --checkpoint"
        )
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        raise CheckpointError(
            f"checkpoint '{path}' was refused: it contains objects other than tensors and plain "
            f"data (tampered or not written by tdrl); use a checkpoint tdrl wrote"
        ) from e
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as e:
        raise CheckpointError(
            f"checkpoint '{path}' is truncated or corrupt ({type(e).__name__}); "
            f"delete it to fall back to the previous one, or pick another with --checkpoint"
        ) from e
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"'{path}' is not a tdrl checkpoint; pick a file from RUN_DIR/checkpoints")
    if payload.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint '{path}' has format version {payload.get('version')}, this tdrl reads "
            f"{VERSION}; use the tdrl version that wrote it"
        )
    if algo is not None and payload.get("algo") != algo:
        raise CheckpointError(
            f"checkpoint '{path}' belongs to algorithm '{payload.get('algo')}', not '{algo}'; "
            f"resume or evaluate it with `tdrl train {payload.get('algo')}`"
        )
    return payload


def list_checkpoints(directory: Path) -> list[tuple[int, Path]]:
    """(step, path) of every `step_*.pt` in a folder, oldest first."""
    found = []
    for p in Path(directory).glob("step_*.pt"):
        m = _STEP_FILE.search(p.name)
        if m:
            found.append((int(m.group(1)), p))
    return sorted(found)


def latest_checkpoint(directory: Path) -> Path | None:
    found = list_checkpoints(directory)
    return found[-1][1] if found else None


def checkpoint_path(directory: Path, step: int) -> Path:
    return Path(directory) / f"step_{step:010d}.pt"
