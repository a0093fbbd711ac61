"""Sample transforms (torchvision-style callables on the sample dicts of docs/design.md).

Every transform has ``get_params(sample, rng)`` (draws everything random, including whether it
applies at all, so a draw can be replayed), ``apply(sample, params)`` and
``__call__(sample, rng=None)``. Without ``rng`` the draw comes from numpy's global RNG (which
``fashionnet.loader`` seeds per worker), so the transforms also work inside a plain
``torchvision.transforms.Compose``. Inputs are never mutated: a new dict is returned.

Geometry: (x, y) pixels, pixel centres at integer coordinates. Landmarks and the bbox move
with the image; a landmark that leaves the frame loses ``visible`` and ``in_picture``.
Paper order (SPEC §2.2): RandomRotation -> BBoxCrop -> Resize -> ElasticWarp ->
HeatmapTargets -> ToTensor -> Normalize; ``Compose`` fuses the first three into one affine
warp (same result within interpolation error, much cheaper).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch

import elasticwarp
from elasticwarp._augment import ElasticSettings, warp_array
from fashionnet._checks import (
    check_choice,
    check_int,
    check_non_negative,
    check_number,
    check_positive,
    check_probability,
)
from fashionnet.heatmaps import gaussian_heatmaps
from fashionnet.vocab import (
    DEFAULT_HEATMAP_SIGMA,
    IMAGENET_MEAN,
    IMAGENET_STD,
    PAPER_EW_ALPHA,
    PAPER_EW_P,
    PAPER_EW_POINTS,
    PAPER_EW_SIGMA,
    PAPER_ROTATION_DEGREES,
    PAPER_ROTATION_P,
    PRESET_ALIASES,
    PRESETS,
)

SEED_BITS = 63


def _global_rng() -> np.random.Generator:
    """A Generator drawn from numpy's global RNG (seeded per DataLoader worker)."""
    return np.random.default_rng(np.random.randint(0, 2**32, size=4))  # noqa: NPY002


def _copy(sample: dict) -> dict:
    return dict(sample)


def _inside(points: np.ndarray, width: int, height: int) -> np.ndarray:
    x, y = points[:, 0], points[:, 1]
    finite = np.isfinite(points).all(axis=1)
    with np.errstate(invalid="ignore"):
        return finite & (x >= 0) & (x <= width - 1) & (y >= 0) & (y <= height - 1)


def _move(sample: dict, matrix: np.ndarray, image: np.ndarray) -> dict:
    """New sample with ``image`` and landmarks/bbox (hull, clipped to the frame) mapped by the
    2x3 forward ``matrix``."""
    out = _copy(sample)
    height, width = image.shape[:2]
    points = sample["landmarks"] @ matrix[:, :2].T + matrix[:, 2]
    inside = _inside(points, width, height)
    out["image"] = image
    out["landmarks"] = points
    out["visible"] = sample["visible"] & inside
    out["in_picture"] = sample["in_picture"] & inside
    x1, y1, x2, y2 = sample["bbox"]
    corners = np.array([[x1, y1], [x2, y1], [x1, y2], [x2, y2]]) @ matrix[:, :2].T + matrix[:, 2]
    box = np.concatenate([corners.min(axis=0), corners.max(axis=0)])
    out["bbox"] = np.clip(box, 0, [width - 1, height - 1, width - 1, height - 1])
    return out


class Transform:
    """Base class: ``p`` is the probability of applying; see the module docstring."""

    p: float = 1.0

    def get_params(self, sample: dict, rng: np.random.Generator) -> dict:
        """Random parameters of one draw; ``{"apply": bool}`` plus transform-specific keys."""
        return {"apply": bool(rng.random() < self.p)} if self.p < 1.0 else {"apply": True}

    def apply(self, sample: dict, params: dict) -> dict:
        """The transformed sample for a draw ``params`` (a copy when it does not apply)."""
        if not isinstance(sample, dict):
            raise TypeError(f"sample must be a dict, got {type(sample).__name__}")
        return self._apply(sample, params) if params.get("apply", True) else _copy(sample)

    def _apply(self, sample: dict, params: dict) -> dict:
        raise TypeError(f"{type(self).__name__} must define _apply(sample, params)")

    def __call__(self, sample: dict, rng: np.random.Generator | None = None) -> dict:
        if not isinstance(sample, dict):
            raise TypeError(f"sample must be a dict, got {type(sample).__name__}")
        return self.apply(sample, self.get_params(sample, _global_rng() if rng is None else rng))

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={v!r}" for k, v in vars(self).items() if not k.startswith("_"))
        return f"{type(self).__name__}({fields})"


class RandomRotation(Transform):
    """Rotate by U(-degrees, degrees) (counter-clockwise on screen for positive angles) about the
    bbox centre onto an enlarged canvas (nothing is cut), replicate border (SPEC §1.4), with
    probability p. Uses ``elasticwarp.rotate``; the new bbox is the hull of the rotated box."""

    def __init__(self, degrees: float = PAPER_ROTATION_DEGREES, p: float = PAPER_ROTATION_P):
        self.degrees = check_positive("degrees", degrees)
        self.p = check_probability("p", p)

    def get_params(self, sample, rng):
        applied = bool(rng.random() < self.p)
        return {"apply": applied, "angle": float(rng.uniform(-self.degrees, self.degrees))}

    def _apply(self, sample, params):
        result = elasticwarp.rotate(
            sample["image"],
            sample["landmarks"],
            sample["bbox"],
            angle_deg=params["angle"],
            expand=True,
            border="replicate",
        )
        out = _move(sample, np.asarray(result.matrix, dtype=np.float64), result.image)
        out["bbox"] = np.asarray(result.bbox, dtype=np.float64)
        return out


class BBoxCrop(Transform):
    """Crop to the bbox grown by ``margin`` (a fraction of its width / height on each side).

    The window starts at (x1 - margin*(x2-x1), y1 - margin*(y2-y1)) (sub-pixel allowed) and
    is round((x2 - x1)*(1 + 2*margin)) + 1 px wide (same for the height); parts outside the
    image replicate its border. Integer windows inside the image are a plain slice.
    """

    def __init__(self, margin: float = 0.0):
        self.margin = check_non_negative("margin", margin)

    def window(self, bbox: np.ndarray) -> tuple[float, float, int, int]:
        """(x0, y0, width, height) of the crop for ``bbox``."""
        x1, y1, x2, y2 = (float(v) for v in bbox)
        width = max(1, round((x2 - x1) * (1 + 2 * self.margin)) + 1)
        height = max(1, round((y2 - y1) * (1 + 2 * self.margin)) + 1)
        return x1 - self.margin * (x2 - x1), y1 - self.margin * (y2 - y1), width, height

    def matrix(self, bbox: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
        x0, y0, width, height = self.window(bbox)
        return np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0]]), (width, height)

    def _apply(self, sample, params):
        image = sample["image"]
        matrix, (width, height) = self.matrix(sample["bbox"])
        x0, y0 = -matrix[0, 2], -matrix[1, 2]
        h, w = image.shape[:2]
        whole = x0 == int(x0) and y0 == int(y0) and x0 >= 0 and y0 >= 0
        if whole and x0 + width <= w and y0 + height <= h:
            cropped = image[int(y0) : int(y0) + height, int(x0) : int(x0) + width].copy()
        else:
            cropped = cv2.warpAffine(
                image, matrix, (width, height), flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )  # fmt: skip
        return _move(sample, matrix, cropped)


class Resize(Transform):
    """Resize to ``size`` x ``size`` px (or (width, height)), bilinear; aspect not kept."""

    def __init__(self, size: int | tuple[int, int] = 224):
        pair = (size, size) if not isinstance(size, tuple | list) else tuple(size)
        if len(pair) != 2:
            raise ValueError(f"size must be an int or (width, height), got {size!r}")
        self.size = tuple(check_int("size", s, 1) for s in pair)

    def matrix(self, width: int, height: int) -> np.ndarray:
        """Forward map of cv2.resize: x' = (x + 0.5) * out/in - 0.5."""
        sx, sy = self.size[0] / width, self.size[1] / height
        return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5]])

    def _apply(self, sample, params):
        image = sample["image"]
        height, width = image.shape[:2]
        resized = cv2.resize(image, self.size, interpolation=cv2.INTER_LINEAR)
        return _move(sample, self.matrix(width, height), resized)


class RotateCropResize(Transform):
    """RandomRotation -> BBoxCrop -> Resize as ONE affine warp from the input image.

    Same semantics as the three in sequence (the crop is taken around the hull of the rotated
    bbox, replicate border), one bilinear interpolation instead of two, and no enlarged canvas.
    It draws exactly what ``rotation`` draws, so a fused and an unfused Compose given the same
    rng produce the same augmentation. Params: {"apply": True, "rotate": bool, "angle": deg}.
    """

    def __init__(self, rotation: RandomRotation, crop: BBoxCrop, resize: Resize):
        self.rotation, self.crop, self.resize = rotation, crop, resize

    def get_params(self, sample, rng):
        drawn = self.rotation.get_params(sample, rng)
        return {"apply": True, "rotate": drawn["apply"], "angle": drawn["angle"]}

    def _apply(self, sample, params):
        if not params["rotate"]:
            return self.resize._apply(self.crop._apply(sample, {}), {})
        x1, y1, x2, y2 = (float(v) for v in sample["bbox"])
        centre = ((x1 + x2) / 2.0, (y1 + y2) / 2.0)
        rotation = cv2.getRotationMatrix2D(centre, params["angle"], 1.0)
        corners = np.array([[x1, y1], [x2, y1], [x1, y2], [x2, y2]])
        corners = corners @ rotation[:, :2].T + rotation[:, 2]
        hull = np.concatenate([corners.min(axis=0), corners.max(axis=0)])
        crop, (width, height) = self.crop.matrix(hull)
        matrix = _compose(self.resize.matrix(width, height), _compose(crop, rotation))
        image = cv2.warpAffine(
            sample["image"], matrix, self.resize.size, flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )  # fmt: skip
        return _move(sample, matrix, image)


def _compose(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """2x3 affine of outer(inner(p))."""
    full = np.vstack([inner, [0.0, 0.0, 1.0]])
    return (np.vstack([outer, [0.0, 0.0, 1.0]]) @ full)[:2]


class ElasticWarp(Transform):
    """The paper's elastic warp (SPEC §1.1-1.2) via elasticwarp, with probability p.

    ``alpha`` and ``sigma`` are in pixels of the image the warp is applied to (224 px after
    the paper's crop/resize). Built on the elastic step of elasticwarp's torchvision and
    albumentations adapters: one ``elasticwarp.Warp`` per draw, its field sampled with a seed
    drawn from the rng (the same field and image as ``elasticwarp.warp(seed=...)``), landmarks
    moved by ``Warp.apply_points(method=...)``; occluded (in-picture but not visible)
    landmarks are tracked too, and a landmark whose content leaves the frame loses visible and
    in_picture. The bbox is left as it is.
    """

    def __init__(
        self,
        p: float = PAPER_EW_P,
        n_points: int = PAPER_EW_POINTS,
        alpha: float = PAPER_EW_ALPHA,
        sigma: float = PAPER_EW_SIGMA,
        method: str = "exact",
        border: str = "constant",
        fill: float = 0,
    ):
        self.p = check_probability("p", p)
        self.n_points = check_int("n_points", n_points, 0)
        self.alpha = check_number("alpha", alpha)
        self.sigma = check_positive("sigma", sigma)
        self.method = check_choice("method", method, elasticwarp.METHODS)
        self.border = check_choice("border", border, elasticwarp.BORDERS)
        self.fill = fill
        # The elastic step of elasticwarp's torchvision / albumentations adapters.
        self._settings = ElasticSettings(
            alpha=self.alpha, sigma=self.sigma, n_points=self.n_points, p=self.p,
            border=self.border, method=self.method,
        )  # fmt: skip

    def get_params(self, sample, rng):
        applied = bool(rng.random() < self.p)
        return {"apply": applied, "seed": int(rng.integers(0, 2**SEED_BITS))}

    def _apply(self, sample, params):
        image = sample["image"]
        warp = self._settings.warp(*image.shape[:2], params["seed"])
        warped = warp_array(warp, image, nearest=False, border=self.border, fill=self.fill)
        points, ok = warp.apply_points(
            sample["landmarks"], sample["in_picture"], method=self.method
        )
        out = _copy(sample)
        kept = np.asarray(ok, dtype=bool) & sample["in_picture"]
        points = np.asarray(points, dtype=np.float64)
        out["image"] = warped
        out["landmarks"] = np.where(np.isfinite(points), points, sample["landmarks"])
        out["in_picture"] = kept
        out["visible"] = sample["visible"] & kept
        return out


class HeatmapTargets(Transform):
    """Add "heatmaps": (8, H, W) float32 Gaussians (``sigma`` px) at the visible landmarks."""

    def __init__(self, sigma: float = DEFAULT_HEATMAP_SIGMA):
        self.sigma = check_positive("sigma", sigma)

    def _apply(self, sample, params):
        out = _copy(sample)
        height, width = sample["image"].shape[:2]
        out["heatmaps"] = gaussian_heatmaps(
            sample["landmarks"], sample["visible"], height, width, self.sigma
        )
        return out


class ToTensor(Transform):
    """Arrays to tensors in the batch layout of docs/design.md; image (3, H, W) float32 in [0, 1].

    landmarks / bbox float32, visible / in_picture / category_set bool, category /
    clothes_type int64, attributes / heatmaps float32; "path" and unknown keys pass through.
    """

    def _apply(self, sample, params):
        out = _copy(sample)
        image = sample["image"]
        if image.dtype != np.uint8 or image.ndim != 3:
            raise TypeError(f"image must be H x W x C uint8, got {image.dtype} {image.shape}")
        tensor = torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))
        out["image"] = tensor.to(torch.float32).div_(255.0)
        for key, dtype in (
            ("landmarks", torch.float32), ("bbox", torch.float32),
            ("visible", torch.bool), ("in_picture", torch.bool),
            ("category_set", torch.bool), ("attributes", torch.float32),
            ("heatmaps", torch.float32),
        ):  # fmt: skip
            if key in sample and isinstance(sample[key], np.ndarray):
                out[key] = torch.as_tensor(sample[key], dtype=dtype)
        for key in ("category", "clothes_type"):
            if key in sample:
                out[key] = torch.tensor(int(sample[key]), dtype=torch.int64)
        return out


class Normalize(Transform):
    """(image - mean) / std per channel on the (3, H, W) float tensor; ImageNet by default."""

    def __init__(self, mean: Sequence[float] = IMAGENET_MEAN, std: Sequence[float] = IMAGENET_STD):
        self.mean = tuple(float(m) for m in mean)
        self.std = tuple(check_positive("std", s) for s in std)
        if len(self.mean) != len(self.std):
            raise ValueError(f"mean and std must have equal lengths, got {mean!r}, {std!r}")
        self._mean = torch.tensor(self.mean).view(-1, 1, 1)
        self._std = torch.tensor(self.std).view(-1, 1, 1)

    def _apply(self, sample, params):
        image = sample["image"]
        if not isinstance(image, torch.Tensor):
            raise TypeError(f"Normalize needs a tensor image (run ToTensor), got {type(image)}")
        out = _copy(sample)
        out["image"] = (image - self._mean) / self._std
        return out


class Compose(Transform):
    """Apply transforms in order with one shared rng; fuses RandomRotation -> BBoxCrop -> Resize
    into a RotateCropResize when ``fuse`` (the result equals the unfused one within
    interpolation error). Params are the list of the stages' params."""

    def __init__(self, transforms: Sequence, fuse: bool = True):
        transforms = list(transforms)
        for t in transforms:
            if not callable(t):
                raise TypeError(f"transforms must be callables, got {t!r}")
        self.transforms = _fuse(transforms) if fuse else transforms

    def get_params(self, sample, rng):
        stages = [
            t.get_params(sample, rng) if isinstance(t, Transform) else None for t in self.transforms
        ]
        return {"apply": True, "stages": stages}

    def _apply(self, sample, params):
        for t, p in zip(self.transforms, params["stages"], strict=True):
            sample = t(sample) if p is None else t.apply(sample, p)
        return sample


def _fuse(transforms: list) -> list:
    out, i = [], 0
    while i < len(transforms):
        a, b, c = (transforms[i : i + 3] + [None, None])[:3]
        fusable = isinstance(a, RandomRotation) and isinstance(b, BBoxCrop)
        if fusable and isinstance(c, Resize):
            out.append(RotateCropResize(a, b, c))
            i += 3
        else:
            out.append(transforms[i])
            i += 1
    return out


def preset(
    name: str,
    size: int = 224,
    *,
    margin: float = 0.0,
    degrees: float = PAPER_ROTATION_DEGREES,
    rotation_p: float = PAPER_ROTATION_P,
    elastic_p: float = PAPER_EW_P,
    n_points: int = PAPER_EW_POINTS,
    alpha: float = PAPER_EW_ALPHA,
    sigma: float = PAPER_EW_SIGMA,
    method: str = "exact",
    heatmap_sigma: float | None = DEFAULT_HEATMAP_SIGMA,
    normalize: bool = True,
    fuse: bool = True,
) -> Compose:
    """The paper's four settings: "none", "R", "EW", "R+EW" (also "R&EW").

    RandomRotation (R) -> BBoxCrop(margin) -> Resize(size) -> ElasticWarp (EW) ->
    HeatmapTargets(heatmap_sigma; None = no heatmaps) -> ToTensor -> Normalize (ImageNet).
    Evaluation uses "none". alpha / sigma are in pixels of the ``size`` image.
    """
    name = PRESET_ALIASES.get(name, name)
    if name not in PRESETS:
        raise ValueError(f"name must be one of {PRESETS} or 'R&EW', got {name!r}")
    stages: list[Transform] = []
    if "R" in name.split("+"):
        stages.append(RandomRotation(degrees, p=rotation_p))
    stages += [BBoxCrop(margin), Resize(size)]
    if "EW" in name:
        stages.append(ElasticWarp(elastic_p, n_points, alpha, sigma, method))
    if heatmap_sigma is not None:
        stages.append(HeatmapTargets(heatmap_sigma))
    stages.append(ToTensor())
    if normalize:
        stages.append(Normalize())
    return Compose(stages, fuse=fuse)
