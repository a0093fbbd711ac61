"""DataFormatError (malformed dataset input, named by file and line) and its collector."""

from __future__ import annotations

from pathlib import Path

from .limits import MAX_PROBLEMS

MAX_QUOTED_CHARS = 60  # longer field values are shortened in messages


class DataFormatError(ValueError):
    """Malformed dataset input.

    ``DataFormatError(path, line, message)`` reads "path:line: message" ("path: message" when
    ``line`` is None). ``DataFormatError(message)`` carries a message only: that is how torch's
    DataLoader rebuilds an error raised in a worker, so the real message (inside the worker's
    traceback) reaches the caller as a DataFormatError. Pickles with its fields.
    """

    def __init__(self, path: str | Path, line: int | None = None, message: str | None = None):
        if message is None:
            if line is not None:
                raise TypeError("DataFormatError(path, line, message) needs a message")
            self.path, self.line, self.message = None, None, str(path)
            super().__init__(self.message)
            return
        self.path = str(path)
        self.line = line
        self.message = message
        super().__init__(self.path, line, message)

    def __str__(self) -> str:
        if self.path is None:
            return self.message
        where = f"{self.path}:{self.line}" if self.line is not None else self.path
        return f"{where}: {self.message}"


def quoted(text: str) -> str:
    """repr of a field value for a message, shortened when long."""
    if len(text) <= MAX_QUOTED_CHARS:
        return repr(text)
    return f"{text[:MAX_QUOTED_CHARS]!r}... ({len(text)} characters)"


def duplicate(path: str | Path, line: int, name: str, first: int) -> DataFormatError:
    """The error for a second row of image ``name`` (its first row on line ``first``)."""
    return DataFormatError(
        path, line, f"duplicate image_name {quoted(name)} (first on line {first})"
    )


class Problems:
    """Collects DataFormatErrors instead of raising them (for ``check-data``).

    A reader given ``problems=None`` raises the first error; given a Problems it records every
    error, skips the offending row and carries on. Only the first MAX_PROBLEMS errors are kept
    (a garbage file has one per line); ``len`` counts all of them, ``dropped`` the rest.
    """

    def __init__(self) -> None:
        self.errors: list[DataFormatError] = []
        self.dropped = 0
        self.kept = MAX_PROBLEMS.value()

    def add(self, error: DataFormatError) -> None:
        if len(self.errors) < self.kept:
            self.errors.append(error)
        else:
            self.dropped += 1

    def __len__(self) -> int:
        return len(self.errors) + self.dropped

    def __iter__(self):
        return iter(self.errors)


def report(error: DataFormatError, problems: Problems | None) -> None:
    """Raise ``error`` when not collecting, else record it."""
    if problems is None:
        raise error
    problems.add(error)
