"""Smoke test of an installed elasticwarp wheel (run by .ci/run and the release workflow):
elasticwarp comes from site-packages, not the checkout, and both framework adapters warp an
image with its keypoints inside their own pipelines."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import albumentations as A
import numpy as np
import torch
from torchvision import tv_tensors
from torchvision.transforms import v2

import elasticwarp
from elasticwarp.albumentations import ElasticWarp as AlbumentationsWarp
from elasticwarp.torchvision import ElasticWarp as TorchvisionWarp

sources = Path(__file__).resolve().parents[1] / "python"
location = Path(elasticwarp.__file__).resolve()
assert sources not in location.parents, f"elasticwarp imported from the checkout: {location}"
assert location.parent.parent.name == "site-packages", location
assert shutil.which("cargo") is None and shutil.which("rustc") is None, "cargo/rustc on PATH"

image = np.zeros((96, 128, 3), np.uint8)
image[30:60, 40:90] = 255
points = np.array([[50.0, 40.0], [80.0, 55.0]])

torch.manual_seed(0)
to_float = v2.ToDtype(torch.float32, scale=True)
pipeline = v2.Compose([v2.RandomRotation(20), TorchvisionWarp(), to_float])
tensor = tv_tensors.Image(torch.from_numpy(image).permute(2, 0, 1))
keypoints = tv_tensors.KeyPoints(torch.tensor(points), canvas_size=(96, 128))
out_image, out_points = pipeline(tensor, keypoints)
assert out_image.dtype == torch.float32 and out_image.shape == (3, 96, 128)
assert isinstance(out_points, tv_tensors.KeyPoints) and out_points.shape == (2, 2)

compose = A.Compose(
    [A.HorizontalFlip(p=1.0), AlbumentationsWarp(p=1.0)],
    keypoint_params=A.KeypointParams(format="xy", remove_invisible=False),
    seed=0,
)
out = compose(image=image, mask=image[..., 0], keypoints=points)
assert out["image"].shape == image.shape and set(np.unique(out["mask"])) <= {0, 255}
assert A.from_dict(A.to_dict(compose)) is not None

py = sys.version.split()[0]
print(f"elasticwarp {elasticwarp.__version__} in {location.parent} (Python {py}): adapters ok")
