"""User-facing errors.

A `UserError` is something the person at the keyboard can fix (an unknown env id, a bad
hyperparameter, a missing checkpoint). The CLI prints its message as one line and exits with
code 2, without a traceback; the Python API lets it propagate like any exception.
"""

from __future__ import annotations

import errno

# errno values of a write that failed because the disk (or the user's quota) is full, or the
# file reached the process's size limit (`ulimit -f`; tdrl's CLI ignores SIGXFSZ, so the write
# fails with EFBIG instead of the signal killing the process without a word)
DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


class UserError(Exception):
    """A problem in the user's input; the message names the problem and the fix."""


class ConfigError(UserError, ValueError):
    """A configuration value or preset key is invalid."""


class CheckpointError(UserError):
    """A checkpoint is missing, truncated, tampered with, or belongs to another algorithm."""
