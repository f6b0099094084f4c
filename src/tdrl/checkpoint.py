"""Checkpoints that hold data, never pickled objects.

A checkpoint is a nested dict of tensors, numbers, strings, lists and dicts, written with
`torch.save` to a temporary file in the same folder, flushed to disk, then renamed over the
target: a reader sees the old file or the new one, never half of one. Loading uses
`torch.load(weights_only=True)`, whose unpickler only rebuilds tensors and plain containers, so
a tampered file cannot run code; it is refused with a clear message instead.

Integrity: the SHA-256 of the bytes `torch.save` wrote is stored in the zip archive's own
comment field (the end-of-central-directory record), so the file stays one ordinary zip that
`torch.load` reads as before, and a checkpoint and its digest are replaced by one rename. Loading
recomputes it: a flipped or overwritten byte anywhere is refused before a tensor is built.
Checkpoints written before digests existed carry none; for them the CRC-32 of every zip member
is checked instead.
NumPy arrays are stored as tensors (weights_only does not admit arrays) and restored by the
algorithm that saved them.
"""

from __future__ import annotations

import errno
import hashlib
import os
import pickle
import re
import resource
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tdrl.errors import DISK_FULL_ERRNOS, CheckpointError, UserError

FORMAT = "tdrl-checkpoint"
VERSION = 1
_STEP_FILE = re.compile(r"step_(\d+)\.pt$")
# a write that fails with less than this free on the checkpoint's disk failed for want of space
# (torch's zip writer reports ENOSPC as an opaque "unexpected pos" RuntimeError)
_DISK_FULL_BYTES = 16 * 2**20
# the zip end-of-central-directory record: signature, 16 bytes of counts and offsets, then the
# 2-byte comment length; torch's writer (miniz) always ends the archive with one, comment empty
_EOCD = b"PK\x05\x06"
_EOCD_SIZE = 22
_DIGEST_TAG = b"tdrl-sha256:"
_DIGEST_COMMENT_SIZE = len(_DIGEST_TAG) + 64
_CHUNK = 8 * 2**20
_FIX = "delete it to fall back to the previous one, or pick another with --checkpoint"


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
    # the writer's PID in the name: clean_stale_temp must not remove a write still under way
    fd, tmp_name = tempfile.mkstemp(prefix=f"{path.name}.{os.getpid()}.", suffix=".tmp",
                                    dir=path.parent)
    try:
        os.chmod(tmp_name, umask_mode())
        with os.fdopen(fd, "w+b") as f:
            torch.save(payload, f)
            f.flush()
            _append_digest(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_name, path)
    except BaseException as e:
        disk_full = _disk_full(e, path.parent, Path(tmp_name))
        Path(tmp_name).unlink(missing_ok=True)
        if disk_full:
            raise CheckpointError(disk_full_message(f"could not write checkpoint '{path}'",
                                                    path.parent, disk_full)) from e
        raise
    return path


def _sha256(f: Any, size: int, tail: bytes = b"") -> str:
    """SHA-256 of the first `size` bytes of the open file `f`, then `tail`; read in chunks so
    a checkpoint with a large replay buffer is never held in memory twice."""
    digest = hashlib.sha256()
    f.seek(0)
    left = size
    while left > 0:
        chunk = f.read(min(_CHUNK, left))
        if not chunk:
            break
        digest.update(chunk)
        left -= len(chunk)
    digest.update(tail)
    return digest.hexdigest()


def _append_digest(f: Any) -> None:
    """Put the SHA-256 of what torch.save wrote into the archive's (empty) zip comment."""
    size = f.seek(0, os.SEEK_END)
    f.seek(size - _EOCD_SIZE)
    eocd = f.read(_EOCD_SIZE)
    if size < _EOCD_SIZE or eocd[:4] != _EOCD or eocd[-2:] != b"\0\0":
        raise RuntimeError("torch.save did not end the checkpoint with an empty zip comment; "
                           "tdrl cannot store its digest there (a torch version tdrl does not know)")
    comment = _DIGEST_TAG + _sha256(f, size).encode()
    f.seek(size - 2)
    f.write(len(comment).to_bytes(2, "little") + comment)


def _stored_digest(f: Any, size: int) -> str | None:
    """The digest in the zip comment, None for a checkpoint written without one; raise
    CheckpointError when the end of the archive is neither (cut off or overwritten)."""
    tail_size = _EOCD_SIZE + _DIGEST_COMMENT_SIZE
    if size >= tail_size:
        f.seek(size - tail_size)
        tail = f.read(tail_size)
        if (tail[:4] == _EOCD and int.from_bytes(tail[20:22], "little") == _DIGEST_COMMENT_SIZE
                and tail[22:].startswith(_DIGEST_TAG)):
            return tail[22 + len(_DIGEST_TAG):].decode("ascii", errors="replace")
    if size >= _EOCD_SIZE:
        f.seek(size - _EOCD_SIZE)
        eocd = f.read(_EOCD_SIZE)
        if eocd[:4] == _EOCD and eocd[-2:] == b"\0\0":
            return None
    raise ValueError("the end of the zip archive is missing")


def verify(path: Path) -> None:
    """Check a checkpoint's bytes without unpickling anything: the stored SHA-256, or for a
    file written before digests existed, the CRC-32 of each zip member. Raise a one-line
    CheckpointError naming the file and the fix."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint '{path}' does not exist; check the path or the run dir")
    try:
        with path.open("rb") as f:
            size = f.seek(0, os.SEEK_END)
            stored = _stored_digest(f, size)
            if stored is not None:
                # what torch.save wrote: everything before the comment, with an empty comment
                body = size - _DIGEST_COMMENT_SIZE - 2
                if _sha256(f, body, b"\0\0") != stored:
                    raise CheckpointError(
                        f"checkpoint '{path}' is corrupt (its SHA-256 does not match the one "
                        f"written with it: the file changed after it was saved); {_FIX}")
                return
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except CheckpointError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, UnicodeDecodeError,
            RuntimeError) as e:
        raise CheckpointError(f"checkpoint '{path}' is truncated or corrupt ({_first_line(e)}); "
                              f"{_FIX}") from e
    if bad is not None:
        raise CheckpointError(f"checkpoint '{path}' is corrupt (member '{bad}' fails its CRC "
                              f"check); {_FIX}")


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return f"{type(error).__name__}: {text.splitlines()[0]}" if text else type(error).__name__


def disk_full_message(what: str, checkpoint_dir: Path | None = None,
                      errnum: int | bool | None = None) -> str:
    """`what` failed on a full disk (or, with errnum EFBIG, at the file size limit): free
    space, then resume from the run's last checkpoint in `checkpoint_dir` (RUN_DIR/checkpoints),
    or start again when there is none (yet)."""
    in_run = (checkpoint_dir is not None and checkpoint_dir.name == "checkpoints"
              and list_checkpoints(checkpoint_dir))
    then = (f"continue the run with `tdrl train --resume {checkpoint_dir.parent}` (its last "
            f"checkpoint is intact)" if in_run else "start again")
    if errnum == errno.EFBIG:
        return (f"{what}: the file size limit (ulimit -f) was reached; raise it "
                f"(`ulimit -f unlimited`), then {then}")
    return f"{what}: no space left on its disk; free disk space, then {then}"


def umask_mode() -> int:
    """The permissions open() gives a new file (0o666 less the umask): mkstemp's 0o600 would
    make a run's files unreadable to the user's group, unlike every other file it writes."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _disk_full(error: BaseException, folder: Path, partial: Path | None = None) -> int | bool:
    """Did this write fail because the disk (or quota) is full, or at the file size limit
    (then errno.EFBIG)? Checked before the temporary file is removed, while the partial write
    still holds the space it took."""
    if isinstance(error, OSError) and error.errno in DISK_FULL_ERRNOS:
        return error.errno or True
    if not isinstance(error, (OSError, RuntimeError)):
        return False  # KeyboardInterrupt and the like are not the disk's doing
    if partial is not None and _at_size_limit(partial):
        return errno.EFBIG  # torch's zip writer reports EFBIG as an opaque RuntimeError too
    try:
        return shutil.disk_usage(folder).free < _DISK_FULL_BYTES
    except OSError:
        return False


def _at_size_limit(partial: Path) -> bool:
    """The partial file reached the process's file size limit (RLIMIT_FSIZE, `ulimit -f`)."""
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit == resource.RLIM_INFINITY:
        return False
    try:
        return partial.stat().st_size >= limit
    except OSError:
        return False


def load(path: Path, algo: str | None = None, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint safely; raise CheckpointError naming the problem and the fix."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint '{path}' does not exist; check the path or the run dir")
    if not zipfile.is_zipfile(path):  # torch.save writes a zip archive; a cut-off one has no index
        if _looks_like_pickle(path):
            raise CheckpointError(
                f"checkpoint '{path}' was refused: it is a bare pickle, not a torch archive of "
                f"tensors and plain data (tampered or not written by tdrl); use a checkpoint tdrl wrote")
        raise CheckpointError(
            f"checkpoint '{path}' is truncated or corrupt (not a complete torch archive); {_FIX}"
        )
    verify(path)  # bytes first: a corrupt file must not reach the unpickler at all
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        raise CheckpointError(
            f"checkpoint '{path}' was refused: it contains objects other than tensors and plain "
            f"data (tampered or not written by tdrl); use a checkpoint tdrl wrote"
        ) from e
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as e:
        raise CheckpointError(
            f"checkpoint '{path}' is truncated or corrupt ({type(e).__name__}); {_FIX}"
        ) from e
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"'{path}' is not a tdrl checkpoint; pick a file from RUN_DIR/checkpoints")
    for key, kinds in (("step", int), ("algo", str), ("state", dict), ("config", dict)):
        if not isinstance(payload.get(key), kinds):
            raise CheckpointError(f"checkpoint '{path}' lacks its '{key}' entry (not written by "
                                  f"this tdrl, or edited); {_FIX}")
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
    """The newest `step_*.pt` by step, intact or not (see `latest_good_checkpoint`)."""
    found = list_checkpoints(directory)
    return found[-1][1] if found else None


def latest_good_checkpoint(directory: Path) -> tuple[Path | None, list[tuple[Path, str]]]:
    """The newest `step_*.pt` whose bytes pass `verify`, and the newer ones it passed over as
    (path, one-line reason), newest first. (None, [...]) when none is intact."""
    skipped: list[tuple[Path, str]] = []
    for _, path in reversed(list_checkpoints(directory)):
        try:
            verify(path)
        except CheckpointError as e:
            skipped.append((path, str(e)))
            continue
        return path, skipped
    return None, skipped


def skipped_warning(skipped: list[tuple[Path, str]], used: Path) -> str:
    """One line for `--resume` falling back past damaged checkpoints to `used`."""
    names = ", ".join(p.name for p, _ in skipped)
    return (f"warning: skipped damaged checkpoint{'s' if len(skipped) > 1 else ''} {names} "
            f"({_reason(skipped[0][1])}); resuming from {used}")


def _reason(message: str) -> str:
    """What is wrong, out of a verify() message ('... is corrupt (WHAT); fix'), for a warning."""
    m = re.search(r"is (?:truncated or corrupt|corrupt) \((.*)\); ", message)
    return m.group(1) if m else message


def clean_stale_temp(directory: Path) -> list[Path]:
    """Remove the `*.tmp` files that killed writes left in a checkpoint folder (a complete
    checkpoint is never a .tmp: it is renamed into place). A temporary file whose writer is
    still running (its PID is in the name) stays: another process may be saving into the same
    run at this moment. Returns what was removed."""
    removed = []
    for tmp in Path(directory).glob("*.tmp"):
        if tmp.is_file() and not _writer_alive(tmp):
            try:
                tmp.unlink()
            except OSError:
                continue  # a folder tdrl cannot write is reported by ensure_writable
            removed.append(tmp)
    return removed


_TMP_PID = re.compile(r"\.pt\.(\d+)\.[^.]*\.tmp$")


def _writer_alive(tmp: Path) -> bool:
    m = _TMP_PID.search(tmp.name)
    if m is None:
        return False  # no PID: not one of save()'s, or from before PIDs were in the name
    pid = int(m.group(1))
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)  # signal 0: only asks whether the process exists
    except (ProcessLookupError, OverflowError):
        return False
    except PermissionError:
        return True  # exists, owned by another user
    return True


def ensure_writable(run_dir: Path) -> None:
    """Create the run dir and its checkpoints/ folder and prove both take a file, before any
    training: a read-only or full place is one line now, not a failed save after hours."""
    run_dir = Path(run_dir)
    target = run_dir
    try:
        for target in (run_dir, run_dir / "checkpoints"):
            target.mkdir(parents=True, exist_ok=True)
            if not os.access(target, os.W_OK | os.X_OK):
                raise PermissionError(errno.EACCES, "Permission denied", str(target))
            fd, probe = tempfile.mkstemp(prefix=".tdrl-write-probe.", suffix=".tmp", dir=target)
            try:
                os.write(fd, b"probe")
            finally:
                os.close(fd)
                Path(probe).unlink(missing_ok=True)
    except OSError as e:
        if e.errno in DISK_FULL_ERRNOS:
            raise UserError(disk_full_message(f"run dir '{run_dir}' cannot take a file",
                                              None, e.errno)) from e
        why = e.strerror or type(e).__name__
        raise UserError(f"run dir '{run_dir}' is not writable ('{target}': {why}); make it "
                        f"writable (chmod u+w) or choose another --run-dir") from e


def _looks_like_pickle(path: Path) -> bool:
    with path.open("rb") as f:
        return f.read(1) == b"\x80"  # pickle protocol 2+ opcode PROTO


def checkpoint_path(directory: Path, step: int) -> Path:
    return Path(directory) / f"step_{step:010d}.pt"
