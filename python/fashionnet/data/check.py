"""``check-data``: find every problem in a dataset at once instead of stopping at the first."""

from __future__ import annotations

from pathlib import Path

from .ctu import read_ctu
from .deepfashion import read_deepfashion
from .errors import DataFormatError, Problems
from .images import image_size, read_image
from .inlab import read_inlab
from .limits import MAX_PROBLEMS
from .sample import check_geometry

CHECKERS = {"deepfashion": read_deepfashion, "ctu": read_ctu, "inlab": read_inlab}


def check_dataset(root: str | Path, fmt: str, *, decode: bool = False) -> tuple[int, Problems]:
    """(number of good records, problems) of the dataset at ``root`` in format ``fmt``.

    Every malformed row, unknown category, missing image, image over the pixel limit and box
    or landmark outside its image is recorded as a DataFormatError (file:line: message); image
    sizes come from the headers. ``decode`` also decodes every image and refuses truncated
    PNG / JPEG files (slow on big datasets).
    """
    if fmt not in CHECKERS:
        raise ValueError(f"fmt must be one of {tuple(CHECKERS)}, got {fmt!r}")
    problems = Problems()
    records = CHECKERS[fmt](root, None, problems=problems)
    good = 0
    for record in records:
        try:
            if decode:
                height, width = read_image(record["path"], verify=True).shape[:2]
            else:
                width, height = image_size(record["path"])
            check_geometry(record, width, height)
        except DataFormatError as error:
            problems.add(error)
            continue
        good += 1
    return good, problems


def format_report(root: str | Path, fmt: str, good: int, problems: Problems) -> str:
    """Problem lines then a one-line summary."""
    lines = [str(error) for error in problems]
    if problems.dropped:
        lines.append(f"... and {problems.dropped} more (set {MAX_PROBLEMS.env} to see them)")
    verdict = "OK" if not len(problems) else f"{len(problems)} problem(s)"
    lines.append(f"{root} ({fmt}): {good} good sample(s), {verdict}")
    return "\n".join(lines)
