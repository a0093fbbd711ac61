"""The run folder: its file names, its lock, the check before a run starts, atomic text and
JSON writes, and the per-epoch logs.

A run folder holds ``config.toml`` (the resolved config), ``metrics.jsonl`` and
``metrics.csv`` (one row per epoch), ``last.pt`` (everything needed to resume), ``best.pt``
(weights of the best validation top-1), after training ``metrics.json`` / ``metrics.md``
(test split, written by :func:`fashionnet.evaluate.write_report`) and ``figures/``; while a
run is going, ``.lock`` (see :func:`locked`).
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import io
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from fashionnet.atomic import write_bytes_atomic

CONFIG_NAME = "config.toml"
LOG_NAME = "metrics.jsonl"
CSV_NAME = "metrics.csv"
LAST_NAME = "last.pt"
BEST_NAME = "best.pt"
FIGURES_DIR = "figures"
LOCK_NAME = ".lock"
#: What a run writes before its first checkpoint.
START_FILES = frozenset({CONFIG_NAME})


class RunFolderError(ValueError):
    """The run folder cannot be used (not empty without --resume, nothing to resume, in use
    by another run, ...)."""


@contextlib.contextmanager
def locked(run_dir: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``run_dir`` (an flock on its LOCK_NAME file) for a run:
    a second run of the same folder raises RunFolderError instead of mixing its files in.
    The folder is created if missing, and removed again on exit if it is still empty."""
    if run_dir.exists() and not run_dir.is_dir():
        raise RunFolderError(f"run folder {str(run_dir)!r} is a file")
    created = not run_dir.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = run_dir / LOCK_NAME
    descriptor = _lock(lock, run_dir)
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)  # before the release: a waiting run makes a new one
        os.close(descriptor)
        if created:
            with contextlib.suppress(OSError):  # not empty: the run wrote something
                run_dir.rmdir()


def _lock(lock: Path, run_dir: Path) -> int:
    """An open descriptor of ``lock`` holding its flock (retried when the file was replaced
    between opening and locking it, as a finishing run unlinks it)."""
    while True:
        descriptor = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(descriptor)
            raise RunFolderError(
                f"run folder {str(run_dir)!r} is in use by another fashionnet train (it "
                f"holds {LOCK_NAME}); wait for that run to end or choose another --out"
            ) from None
        try:
            current = os.stat(lock).st_ino == os.fstat(descriptor).st_ino
        except FileNotFoundError:
            current = False
        if current:
            return descriptor
        os.close(descriptor)


def prepare_run_folder(run_dir: Path, resume: bool) -> str | None:
    """Check the run folder (call it holding :func:`locked`); returns an error message or
    None. A fresh run needs a folder holding nothing but what a run writes before its first
    checkpoint (START_FILES: a run killed that early is started again); a resume needs
    ``last.pt`` in it. Never deletes or overwrites anything."""
    names = {p.name for p in run_dir.iterdir()} - {LOCK_NAME}
    if resume:
        if (run_dir / LAST_NAME).is_file():
            return None
        if names <= START_FILES:
            return (
                f"nothing to resume in {str(run_dir)!r}: the run stopped before its first "
                f"checkpoint ({LAST_NAME}); start it again without --resume"
            )
        return f"nothing to resume: {str(run_dir / LAST_NAME)!r} does not exist"
    if names - START_FILES:
        shown = sorted(names)[:5]
        return (
            f"run folder {str(run_dir)!r} is not empty (holds {', '.join(shown)}); pass "
            "--resume to continue the run saved there, or choose another --out"
        )
    return None


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) atomically (:func:`fashionnet.atomic.write_atomic`)."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: Path, data: Any) -> None:
    """``data`` as indented JSON (NaN refused), written atomically."""
    write_text_atomic(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def write_logs(run_dir: Path, history: list[dict[str, Any]]) -> None:
    """(Re)write metrics.jsonl and metrics.csv from the epoch history."""
    write_text_atomic(
        run_dir / LOG_NAME, "".join(json.dumps(row, allow_nan=False) + "\n" for row in history)
    )
    columns = list(dict.fromkeys(key for row in history for key in row))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns)
    writer.writeheader()
    writer.writerows(history)
    write_text_atomic(run_dir / CSV_NAME, buffer.getvalue())
