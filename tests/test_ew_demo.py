"""`python -m elasticwarp demo` writes the paper's Fig. 2 grid as a PNG."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import elasticwarp as ew

cv2 = pytest.importorskip("cv2", reason="the demo draws and writes with opencv")
if not hasattr(ew, "warp"):
    pytest.skip("the elasticwarp core extension is not built", allow_module_level=True)

from elasticwarp.__main__ import GARMENT_SIZE, GRID_COLS, GRID_ROWS  # noqa: E402


def run_demo(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "elasticwarp", "demo", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
    )


def red_pixels(image):
    blue, green, red = (image[..., c].astype(int) for c in range(3))
    return (red > 200) & (green < 60) & (blue < 60)


def test_builtin_garment_figure(tmp_path):
    out = tmp_path / "fig2.png"
    done = run_demo("--out", str(out), "--seed", "3", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    figure = cv2.imread(str(out), cv2.IMREAD_COLOR)
    assert figure is not None
    assert figure.shape == (GRID_ROWS * GARMENT_SIZE, GRID_COLS * GARMENT_SIZE, 3)
    tiles = [
        figure[r * GARMENT_SIZE : (r + 1) * GARMENT_SIZE, c * GARMENT_SIZE : (c + 1) * GARMENT_SIZE]
        for r in range(GRID_ROWS)
        for c in range(GRID_COLS)
    ]
    assert all(red_pixels(tile).sum() > 20 for tile in tiles)  # crosses in every tile
    assert len({tile.tobytes() for tile in tiles}) == len(tiles)  # five different warps


def test_user_image_and_landmarks(tmp_path):
    rng = np.random.default_rng(0)
    image = np.full((60, 80, 3), 128, np.uint8)
    image[10:50, 20:60] = rng.integers(0, 100, (40, 40, 3))
    cv2.imwrite(str(tmp_path / "in.png"), image)
    (tmp_path / "lm.json").write_text(json.dumps([[30, 20], None, [50.5, 40]]))
    out = tmp_path / "sub" / "grid.png"
    done = run_demo(
        "--out", str(out), "--image", str(tmp_path / "in.png"),
        "--landmarks", str(tmp_path / "lm.json"),
        "--alpha", "60", "--sigma", "8", "--n-points", "2", cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    figure = cv2.imread(str(out), cv2.IMREAD_COLOR)
    assert figure.shape == (GRID_ROWS * 60, GRID_COLS * 80, 3)
    assert red_pixels(figure[:60, :80]).any()


@pytest.mark.parametrize(
    ("setup", "args", "message"),
    [
        (None, ["--image", "missing.png"], "no such file"),
        ("bad-json", ["--image", "in.png", "--landmarks", "lm.json"], "not valid JSON"),
        ("bad-entry", ["--image", "in.png", "--landmarks", "lm.json"], "entry 1"),
        (None, ["--landmarks", "lm.json"], "needs --image"),
    ],
)
def test_clear_errors(tmp_path, setup, args, message):
    cv2.imwrite(str(tmp_path / "in.png"), np.zeros((10, 10, 3), np.uint8))
    if setup == "bad-json":
        (tmp_path / "lm.json").write_text("[[1, 2], ")
    elif setup == "bad-entry":
        (tmp_path / "lm.json").write_text("[[1, 2], [3]]")
    done = run_demo("--out", str(tmp_path / "x.png"), *args, cwd=tmp_path)
    assert done.returncode == 2
    assert message in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "x.png").exists()
