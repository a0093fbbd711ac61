"""The run folder: its file names, the check before a run starts, atomic text and JSON
writes, and the per-epoch logs.

A run folder holds ``config.toml`` (the resolved config), ``metrics.jsonl`` and
``metrics.csv`` (one row per epoch), ``last.pt`` (everything needed to resume), ``best.pt``
(weights of the best validation top-1), after training ``metrics.json`` / ``metrics.md``
(test split, written by :func:`fashionnet.evaluate.write_report`) and ``figures/``.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

CONFIG_NAME = "config.toml"
LOG_NAME = "metrics.jsonl"
CSV_NAME = "metrics.csv"
LAST_NAME = "last.pt"
BEST_NAME = "best.pt"
FIGURES_DIR = "figures"


class RunFolderError(ValueError):
    """The run folder cannot be used (not empty without --resume, nothing to resume, ...)."""


def prepare_run_folder(run_dir: Path, resume: bool) -> str | None:
    """Check the run folder; returns an error message or None. A fresh run needs a missing or
    empty folder; a resume needs ``last.pt`` in it. Never deletes or overwrites anything."""
    if resume:
        if not (run_dir / LAST_NAME).is_file():
            return f"nothing to resume: {str(run_dir / LAST_NAME)!r} does not exist"
        return None
    if run_dir.exists() and not run_dir.is_dir():
        return f"run folder {str(run_dir)!r} is a file"
    if run_dir.is_dir() and any(run_dir.iterdir()):
        names = sorted(p.name for p in run_dir.iterdir())[:5]
        return (
            f"run folder {str(run_dir)!r} is not empty (holds {', '.join(names)}); pass "
            "--resume to continue the run saved there, or choose another --out"
        )
    return None


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to a temporary file beside ``path``, then rename it over
    ``path``: a reader never sees a half-written file."""
    temp = path.with_name(f".{path.name}.tmp")
    temp.write_text(text, encoding="utf-8")
    os.replace(temp, path)


def write_json_atomic(path: Path, data: Any) -> None:
    """``data`` as indented JSON (NaN refused), written atomically."""
    write_text_atomic(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def write_logs(run_dir: Path, history: list[dict[str, Any]]) -> None:
    """(Re)write metrics.jsonl and metrics.csv from the epoch history."""
    write_text_atomic(run_dir / LOG_NAME, "".join(json.dumps(row) + "\n" for row in history))
    columns = list(dict.fromkeys(key for row in history for key in row))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns)
    writer.writeheader()
    writer.writerows(history)
    write_text_atomic(run_dir / CSV_NAME, buffer.getvalue())
