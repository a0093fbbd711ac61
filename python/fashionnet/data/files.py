"""Bounded, checked reading of dataset files (limits in fashionnet.data.limits).

A file is opened only when it is a regular file (never a FIFO, device or directory, even
behind a symlink) no larger than its limit, so a hostile path cannot hang or exhaust memory.
Text is UTF-8 (a leading byte-order mark is dropped); a line that is not UTF-8 or is longer
than MAX_LINE_BYTES is a DataFormatError naming the file and line, and a collecting reader
skips it and goes on. ``RootGuard`` keeps image paths inside the dataset root.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from .errors import DataFormatError, Problems, report
from .limits import MAX_ANNOTATION_BYTES, MAX_LINE_BYTES, Limit

BOM = b"\xef\xbb\xbf"
_READ_CHUNK = 1 << 16


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a plain file"


def open_checked(path: str | Path, limit: Limit, what: str = "file") -> BinaryIO:
    """``path`` opened for binary reading after checking it is a regular file within ``limit``.

    Opens non-blocking (a FIFO swapped in after a check cannot hang the open) and checks the
    open descriptor, so the check and the read see the same file.
    """
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise DataFormatError(path, None, f"{what} missing") from None
    except OSError as error:
        raise DataFormatError(path, None, f"cannot open {what}: {error.strerror}") from None
    except ValueError:  # a NUL character in the path
        raise DataFormatError(path, None, f"cannot open {what}: a NUL in its path") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise DataFormatError(
                path, None, f"{what} is not a regular file ({_kind(info.st_mode)})"
            )
        allowed = limit.value()
        if info.st_size > allowed:
            msg = (f"{what} has {info.st_size} bytes, more than the {allowed} allowed "
                   f"(set {limit.env} to raise the limit)")  # fmt: skip
            raise DataFormatError(path, None, msg)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes(path: str | Path, limit: Limit, what: str = "file") -> bytes:
    """The whole content of a checked file (never more than ``limit`` bytes; the buffer is
    sized by the file, not by the limit)."""
    with open_checked(path, limit, what) as handle:
        size = min(os.fstat(handle.fileno()).st_size, limit.value())
        data = handle.read(size + 1)
        if len(data) > size:  # the file grew since fstat: read on, up to the limit
            data += handle.read(limit.value() + 1 - len(data))
    if len(data) > limit.value():
        raise DataFormatError(path, None, f"{what} grew beyond {limit.value()} bytes while read")
    return data


def _not_utf8(path, number: int, byte: int, column: int) -> DataFormatError:
    return DataFormatError(
        path, number, f"not UTF-8: byte 0x{byte:02x} at byte {column} of the line"
    )


def decode_line(raw: bytes, path: str | Path, number: int) -> str:
    """UTF-8 text of one line, or DataFormatError naming the line and the offending byte."""
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise _not_utf8(path, number, raw[error.start], error.start + 1) from None


def decode_text(data: bytes, path: str | Path) -> str:
    """UTF-8 text of a whole file (BOM dropped); the error names the line of a bad byte."""
    if data.startswith(BOM):
        data = data[len(BOM) :]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        number = data.count(b"\n", 0, error.start) + 1
        column = error.start - data.rfind(b"\n", 0, error.start)
        raise _not_utf8(path, number, data[error.start], column) from None


def iter_lines(
    path: str | Path,
    problems: Problems | None,
    limit: Limit = MAX_ANNOTATION_BYTES,
    what: str = "file",
) -> Iterator[tuple[int, str]]:
    """(1-based line number, text without the line break) of each line of a checked file.

    A file that cannot be opened is reported and yields nothing; see ``lines_of``.
    """
    try:
        handle = open_checked(path, limit, what)
    except DataFormatError as error:
        report(error, problems)
        return
    with handle:
        yield from lines_of(handle, path, problems)


def lines_of(
    handle: BinaryIO, path: str | Path, problems: Problems | None
) -> Iterator[tuple[int, str]]:
    """(line number, text) of each line of an open file; lines that are not UTF-8 or longer
    than MAX_LINE_BYTES are reported (raised, or recorded and skipped)."""
    max_line = MAX_LINE_BYTES.value()
    number = 0
    while True:
        raw = handle.readline(max_line + 1)
        if not raw:
            return
        number += 1
        if number == 1 and raw.startswith(BOM):
            raw = raw[len(BOM) :]
        if len(raw) > max_line and not raw.endswith(b"\n"):
            msg = f"line longer than {max_line} bytes (set {MAX_LINE_BYTES.env} to raise the limit)"
            report(DataFormatError(path, number, msg), problems)
            _skip_line(handle)
            continue
        try:
            text = decode_line(raw, path, number)
        except DataFormatError as error:
            report(error, problems)
            continue
        yield number, text.rstrip("\r\n")


def _skip_line(handle: BinaryIO) -> None:
    while True:
        chunk = handle.readline(_READ_CHUNK)
        if not chunk or chunk.endswith(b"\n"):
            return


class RootGuard:
    """Checks that paths named by annotation files stay inside a dataset root.

    A path leaves the root when it is absolute elsewhere, climbs out with ``..``, or is (or
    lies in) a symlink to somewhere outside; a NUL character is refused too (the OS cannot
    resolve it). ``problem(path)`` is None or a reason.
    """

    def __init__(self, root: str | Path):
        self.root = os.path.realpath(root)
        self._real_dirs: dict[str, str] = {}

    def _real(self, path: str) -> str:
        parent, name = os.path.split(path)
        if name in ("", ".", ".."):
            return os.path.realpath(path)
        real_parent = self._real_dirs.get(parent)
        if real_parent is None:
            real_parent = self._real_dirs.setdefault(parent, os.path.realpath(parent))
        real = os.path.join(real_parent, name)
        return os.path.realpath(real) if os.path.islink(real) else real

    def problem(self, path: str | Path) -> str | None:
        path = os.fspath(path)
        if "\0" in path:
            return "contains a NUL character"
        real = self._real(path if os.path.isabs(path) else os.path.join(os.getcwd(), path))
        if real == self.root or real.startswith(self.root.rstrip(os.sep) + os.sep):
            return None
        return f"lies outside the dataset root {self.root} (resolves to {real})"
