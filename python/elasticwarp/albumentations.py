"""elasticwarp in albumentations pipelines (SPEC §3.3): :class:`ElasticWarp`.

    import albumentations as A
    from elasticwarp.albumentations import ElasticWarp
    pipeline = A.Compose([A.HorizontalFlip(), ElasticWarp(p=0.5)])

Needs albumentations 2 (``pip install "elasticwarp[albumentations]"``).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

try:
    from albumentations.core.transforms_interface import BaseTransformInitSchema, DualTransform
    from pydantic import Field
except ImportError as error:  # pragma: no cover - exercised in a venv without albumentations
    raise ImportError(
        "elasticwarp.albumentations needs albumentations 2: "
        'pip install "elasticwarp[albumentations]"'
    ) from error

from . import _validation as check
from ._augment import ElasticSettings, move_boxes, warp_array
from ._warp import Warp

#: Half-step (px) of the central differences that turn keypoint angles and scales.
_JACOBIAN_STEP = 0.5


class ElasticWarp(DualTransform):
    """The paper's elastic warp as an albumentations DualTransform, with probability ``p``.

    Each application draws a field of ``n_points`` Gaussian impulses (``alpha``, ``sigma`` in
    pixels, SPEC §1.1) from the transform's random generator (``A.Compose(seed=...)`` and
    ``set_random_seed`` replay it), shared by all targets of the call: images (bilinear,
    ``border`` / ``fill``), masks (nearest, ``fill_mask``: only input labels), keypoints in
    any albumentations format (moved by the exact inverse of the field, ``method``; angles and
    scales turned by the local Jacobian of the warp; a keypoint whose content left the frame
    becomes NaN, which ``remove_invisible`` drops) and bboxes (the axis-aligned hull of the
    warped box region, SPEC §3.1; a box left with no pixel becomes empty and is filtered).
    Its draw is a Warp in the params, so ``ReplayCompose`` replays it exactly, and it
    serializes with ``A.to_dict`` / ``A.from_dict``.
    """

    class InitSchema(BaseTransformInitSchema):
        alpha: float = Field(ge=0)
        sigma: float = Field(gt=0)
        n_points: int = Field(ge=0)
        border: Literal["constant", "replicate", "reflect"]
        fill: tuple[float, ...] | float
        fill_mask: tuple[float, ...] | float
        method: Literal["exact", "paper"]

    def __init__(
        self,
        alpha: float = 500.0,
        sigma: float = 40.0,
        n_points: int = 3,
        p: float = 0.5,
        border: Literal["constant", "replicate", "reflect"] = "constant",
        fill: tuple[float, ...] | float = 0,
        fill_mask: tuple[float, ...] | float = 0,
        method: Literal["exact", "paper"] = "exact",
    ) -> None:
        super().__init__(p=p)
        self._settings = ElasticSettings(
            alpha=alpha, sigma=sigma, n_points=n_points, p=p, border=border, method=method
        )
        self.alpha, self.sigma, self.n_points = alpha, sigma, n_points
        self.border, self.method = border, method
        self.fill, self.fill_mask = fill, fill_mask

    def get_transform_init_args_names(self) -> tuple[str, ...]:
        return ("alpha", "sigma", "n_points", "border", "fill", "fill_mask", "method")

    def get_params_dependent_on_data(
        self, params: dict[str, Any], data: dict[str, Any]
    ) -> dict[str, Any]:
        height, width = params["shape"][:2]
        seed = int(self.random_generator.integers(0, 2**check.SEED_BITS))
        return {"warp": self._settings.warp(height, width, seed)}

    def apply(self, img: np.ndarray, warp: Warp, **params: Any) -> np.ndarray:
        return warp_array(warp, img, nearest=False, border=self.border, fill=self.fill)

    def apply_to_mask(self, mask: np.ndarray, warp: Warp, **params: Any) -> np.ndarray:
        return warp_array(warp, mask, nearest=True, border=self.border, fill=self.fill_mask)

    def apply_to_keypoints(self, keypoints: np.ndarray, warp: Warp, **params: Any) -> np.ndarray:
        """(N, 5+) keypoints in albumentations' internal layout (x, y, z, angle in radians,
        scale, extra columns...)."""
        out = np.array(keypoints, dtype=keypoints.dtype, copy=True)
        if len(out) == 0:
            return out
        centres = np.asarray(keypoints[:, :2], dtype=np.float64)
        h = _JACOBIAN_STEP
        probes = np.concatenate(
            [centres, centres + [h, 0], centres - [h, 0], centres + [0, h], centres - [0, h]]
        )
        moved, visible = warp.apply_points(probes, method=self.method)
        moved, visible = moved.reshape(5, -1, 2), visible.reshape(5, -1)
        out[:, :2] = np.where(visible[0][:, None], moved[0], np.nan)
        # Local Jacobian of the forward map: columns d/dx and d/dy.
        jx = (moved[1] - moved[2]) / (2 * h)
        jy = (moved[3] - moved[4]) / (2 * h)
        turned = visible.all(axis=0)
        angle = keypoints[:, 3].astype(np.float64)
        direction = np.cos(angle)[:, None] * jx + np.sin(angle)[:, None] * jy
        new_angle = np.mod(np.arctan2(direction[:, 1], direction[:, 0]), 2 * np.pi)
        det = np.abs(jx[:, 0] * jy[:, 1] - jx[:, 1] * jy[:, 0])
        out[:, 3] = np.where(turned, new_angle, angle)
        out[:, 4] = np.where(turned, keypoints[:, 4] * np.sqrt(det), keypoints[:, 4])
        return out

    def apply_to_bboxes(self, bboxes: np.ndarray, warp: Warp, **params: Any) -> np.ndarray:
        """(N, 4+) bboxes in albumentations' internal layout (normalised x_min, y_min, x_max,
        y_max, extra columns...)."""
        out = np.array(bboxes, copy=True)
        if len(out) == 0:
            return out
        height, width = warp.input_shape
        scale = np.array([width, height, width, height], dtype=np.float64)
        moved = move_boxes(warp, bboxes[:, :4] * scale)
        moved[np.isnan(moved).any(axis=1)] = 0.0  # empty: the filter drops it
        out[:, :4] = moved / scale
        return out
