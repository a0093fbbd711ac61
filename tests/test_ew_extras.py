"""The adapters are optional: elasticwarp imports with numpy alone, and an adapter without its
framework raises an ImportError naming the extra to install."""

from __future__ import annotations

import subprocess
import sys

import pytest

FRAMEWORKS = ("torch", "torchvision", "albumentations", "kornia", "scipy", "cv2", "PIL")


def run_without(blocked: tuple[str, ...], code: str) -> subprocess.CompletedProcess:
    """Runs ``code`` in a child interpreter where importing any of ``blocked`` fails."""
    prelude = f"import sys\nfor name in {blocked!r}:\n    sys.modules[name] = None\n"
    return subprocess.run(
        [sys.executable, "-c", prelude + code], capture_output=True, text=True, timeout=120
    )


def test_elasticwarp_imports_and_warps_with_numpy_alone():
    done = run_without(
        FRAMEWORKS,
        "import numpy as np, elasticwarp as ew\n"
        "print(ew.warp(np.zeros((8, 8), np.uint8), seed=1).image.shape)",
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "(8, 8)"


@pytest.mark.parametrize(
    ("module", "missing", "extra"),
    [
        ("elasticwarp.torchvision", "torchvision", "elasticwarp[torchvision]"),
        ("elasticwarp.torchvision", "torch", "elasticwarp[torchvision]"),
        ("elasticwarp.albumentations", "albumentations", "elasticwarp[albumentations]"),
    ],
)
def test_an_adapter_without_its_framework_names_the_extra(module, missing, extra):
    done = run_without((missing,), f"import {module}")
    assert done.returncode != 0
    assert "ImportError" in done.stderr and extra in done.stderr, done.stderr
