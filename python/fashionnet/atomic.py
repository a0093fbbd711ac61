"""Atomic file writes that clean up after themselves and say so when the disk is full.

Every file fashionnet writes (checkpoints, run logs, reports, predictions, figures) goes
through :func:`write_atomic`: the bytes go to a temporary file ``.<name>.<random>.tmp`` beside
the target, are flushed and fsync'ed, and the file is renamed over the target (the folder is
fsync'ed too), so a reader never sees a half-written file. Whatever fails, the temporary file
is removed; a full disk (ENOSPC, EDQUOT, or EFBIG from a file-size limit) raises
:class:`DiskFullError` "no space left on <path> (N bytes needed, M free)". Only a process
killed mid-write leaves its temporary file behind: :func:`remove_stale_temps` clears them
(``train`` does at start, holding the run folder's lock).
"""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

TEMP_PREFIX = "."
TEMP_SUFFIX = ".tmp"
#: errno values that mean "the data does not fit" (EFBIG: RLIMIT_FSIZE or the filesystem's
#: largest file).
FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})


class DiskFullError(OSError):
    """A write that did not fit on its filesystem (its temporary file is removed); ``errno``
    is the one the write failed with."""


class _Counter:
    """A write-only stream that counts the bytes written to it."""

    def __init__(self) -> None:
        self.size = 0

    def write(self, data) -> int:
        size = memoryview(data).nbytes
        self.size += size
        return size

    def flush(self) -> None:
        """Nothing is buffered."""


def _full_error(error: BaseException) -> OSError | None:
    """The OSError of a full disk behind ``error`` (libraries such as torch wrap it)."""
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if isinstance(error, OSError) and error.errno in FULL_ERRNOS:
            return error
        error = error.__cause__ or error.__context__
    return None


def _needed(write: Callable[[BinaryIO], object]) -> int | str:
    """The bytes ``write`` writes (it runs again, into a counter)."""
    counter = _Counter()
    try:
        write(counter)
    except Exception:  # noqa: BLE001 - a writer that cannot run twice: size unknown
        return "unknown"
    return counter.size


def _free(folder: Path) -> str:
    try:
        return f", {shutil.disk_usage(folder).free} free"
    except OSError:
        return ""


def write_atomic(path: str | Path, write: Callable[[BinaryIO], object]) -> Path:
    """Create or replace ``path`` with what ``write(stream)`` writes to a binary stream;
    see the module docstring. Returns ``path``.

    Raises:
        DiskFullError: the filesystem is full (the message gives the bytes needed).
        OSError: any other write error (the temporary file is removed in every case).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temp = tempfile.mkstemp(
        prefix=f"{TEMP_PREFIX}{path.name}.", suffix=TEMP_SUFFIX, dir=path.parent
    )
    try:
        with os.fdopen(handle, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temp, path)
    except BaseException as error:
        Path(temp).unlink(missing_ok=True)
        full = _full_error(error)
        if full is None:
            raise
        message = (
            f"no space left on {path} ({_needed(write)} bytes needed{_free(path.parent)}): "
            f"{full.strerror}"
        )
        disk_full = DiskFullError(message)
        disk_full.errno = full.errno
        raise disk_full from error
    _fsync_folder(path.parent)
    return path


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """:func:`write_atomic` of ``data``."""
    return write_atomic(path, lambda stream: stream.write(data))


def _fsync_folder(folder: Path) -> None:
    try:
        descriptor = os.open(folder, os.O_RDONLY)
    except OSError:  # e.g. Windows cannot open folders
        return
    try:
        os.fsync(descriptor)
    except OSError:
        pass
    finally:
        os.close(descriptor)


def is_temp(name: str) -> bool:
    """Whether a file name is one of :func:`write_atomic`'s temporary files."""
    return name.startswith(TEMP_PREFIX) and name.endswith(TEMP_SUFFIX)


def remove_stale_temps(folder: str | Path) -> list[str]:
    """Delete the temporary files that killed writers left in ``folder`` (the caller must
    know that nobody writes there now); returns their names."""
    removed = []
    for entry in sorted(Path(folder).iterdir()):
        if is_temp(entry.name) and entry.is_file() and not entry.is_symlink():
            entry.unlink(missing_ok=True)
            removed.append(entry.name)
    return removed
