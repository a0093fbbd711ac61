"""Sample transforms (torchvision-style callables on the sample dicts of docs/design.md).

Every transform has ``get_params(sample, rng)`` (draws everything random, including whether it
applies at all, so a draw can be replayed), ``apply(sample, params)`` and
``__call__(sample, rng)``. The rng is a ``numpy.random.Generator`` and nothing here ever
draws from numpy's global RNG: a transform that draws refuses to run without one
(``fashionnet.loader.AugmentedDataset`` hands every sample its own seeded rng, in training
and evaluation alike). Transforms that draw nothing also run without an rng, e.g. inside a
plain ``torchvision.transforms.Compose``. Inputs are never mutated: a new dict is returned.

Geometry: (x, y) pixels, pixel centres at integer coordinates. The geometric transforms
(:class:`GeometricTransform`: RandomRotation, BBoxCrop, Resize, ElasticWarp) resample nothing
themselves: each appends its stages to an ``elasticwarp.Warp`` (SPEC §3.1), and the base class
applies that Warp ONCE to the image, the landmarks and the bbox (the visible / in_picture /
bbox bookkeeping lives there only). ``Compose`` builds one Warp per sample for every run of
consecutive geometric transforms, so the paper's RandomRotation -> BBoxCrop -> Resize ->
ElasticWarp (SPEC §2.2) is one resampling of the decoded image. The image border is
"replicate" (SPEC §1.4): content beyond the picture's edge repeats its edge pixels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

import elasticwarp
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
#: Border mode of the one resampling (SPEC §1.4: the paper's rotation replicates the edge).
BORDER = "replicate"


def _copy(sample: dict) -> dict:
    return dict(sample)


def _check_sample(sample: object) -> None:
    if not isinstance(sample, dict):
        raise TypeError(f"sample must be a dict, got {type(sample).__name__}")


class Transform:
    """Base class: ``p`` is the probability of applying; see the module docstring.

    ``draws`` says whether ``get_params`` uses the rng (then ``__call__`` needs one)."""

    p: float = 1.0

    @property
    def draws(self) -> bool:
        return self.p < 1.0

    def get_params(self, sample: dict, rng: np.random.Generator | None) -> dict:
        """Random parameters of one draw; ``{"apply": bool}`` plus transform-specific keys."""
        return {"apply": bool(rng.random() < self.p)} if self.p < 1.0 else {"apply": True}

    def apply(self, sample: dict, params: dict) -> dict:
        """The transformed sample for a draw ``params`` (a copy when it does not apply)."""
        _check_sample(sample)
        return self._apply(sample, params) if params.get("apply", True) else _copy(sample)

    def _apply(self, sample: dict, params: dict) -> dict:
        raise TypeError(f"{type(self).__name__} must define _apply(sample, params)")

    def __call__(self, sample: dict, rng: np.random.Generator | None = None) -> dict:
        _check_sample(sample)
        if rng is None and self.draws:
            raise TypeError(
                f"{type(self).__name__} draws random parameters: pass rng, a seeded "
                "numpy.random.Generator (fashionnet.loader.AugmentedDataset gives each sample "
                "its own); fashionnet never draws from numpy's global RNG"
            )
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        return self.apply(sample, self.get_params(sample, rng))

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={v!r}" for k, v in vars(self).items() if not k.startswith("_"))
        return f"{type(self).__name__}({fields})"


def current_bbox(warp: elasticwarp.Warp, bbox: np.ndarray) -> np.ndarray:
    """The input ``bbox`` (x1, y1, x2, y2) as the stages of ``warp`` so far move it: the
    axis-aligned hull of its moved corners, clipped to the current frame (SPEC §1.4); an axis
    with a NaN corner coordinate is NaN. Used to place a stage (the crop window, the rotation
    centre); the sample's final bbox comes from ``Warp.apply_boxes``."""
    if len(warp) == 0:
        return np.asarray(bbox, dtype=np.float64)
    x1, y1, x2, y2 = np.asarray(bbox, dtype=np.float64).tolist()
    corners, _ = warp.apply_points(np.array([x1, y1, x2, y1, x1, y2, x2, y2]).reshape(4, 2))
    xs, ys = corners.T.tolist()  # plain floats: four corners, cheaper than numpy reductions
    height, width = warp.shape
    (left, right), (top, bottom) = _clipped_span(*xs, width - 1.0), _clipped_span(*ys, height - 1.0)
    return np.array([left, top, right, bottom])


def _clipped_span(a: float, b: float, c: float, d: float, last: float) -> tuple[float, float]:
    """(min, max) of a, b, c, d clipped to [0, last] (a signed zero becomes +0.0); NaN, NaN
    when any is NaN: exactly what numpy's min/max and clip give."""
    if a != a or b != b or c != c or d != d:  # NaN
        return math.nan, math.nan
    low, high = min(a, b, c, d), max(a, b, c, d)
    return (min(low, last) if low > 0 else 0.0), (min(high, last) if high > 0 else 0.0)


class GeometricTransform(Transform):
    """A transform that moves content: subclasses provide the geometry, ``extend(warp,
    sample, params)``, which appends their stages for one draw to ``warp`` (an
    ``elasticwarp.Warp`` on the sample's input image, holding the stages of the transforms
    before it; ``sample`` is that input sample). This class applies the Warp once
    (:meth:`warp_sample`), as albumentations' DualTransform applies one draw to every
    target."""

    #: Landmark recovery through elastic stages (``Warp.apply_points``'s method).
    method: str = "exact"

    def extend(self, warp: elasticwarp.Warp, sample: dict, params: dict) -> elasticwarp.Warp:
        raise TypeError(f"{type(self).__name__} must define extend(warp, sample, params)")

    def _apply(self, sample, params):
        warp = self.extend(identity_warp(sample), sample, params)
        return self.warp_sample(sample, warp, self.method)

    @staticmethod
    def warp_sample(sample: dict, warp: elasticwarp.Warp, method: str = "exact") -> dict:
        """A new sample: the image resampled once through ``warp`` (bilinear, antialiased
        when it shrinks more than 2x, replicate border), landmarks by ``Warp.apply_points``
        (the in-picture ones tracked, occluded included: a landmark whose content leaves a
        stage's frame or is lost by an elastic stage loses ``in_picture`` and ``visible``),
        the bbox by ``Warp.apply_boxes`` (the hull of the warped box region, clipped to the
        frame; NaN when nothing of it is left). An empty Warp returns a copy."""
        if len(warp) == 0:
            return _copy(sample)
        out = _copy(sample)
        out["image"] = warp.apply_image(sample["image"], border=BORDER)
        points, kept = warp.apply_points(sample["landmarks"], sample["in_picture"], method=method)
        out["landmarks"] = points
        out["in_picture"] = sample["in_picture"] & kept
        out["visible"] = sample["visible"] & kept
        boxes, _ = warp.apply_boxes(np.asarray(sample["bbox"], dtype=np.float64)[None])
        out["bbox"] = boxes[0]
        return out


def identity_warp(sample: dict) -> elasticwarp.Warp:
    """The identity ``elasticwarp.Warp`` on the sample's image."""
    height, width = sample["image"].shape[:2]
    return elasticwarp.Warp(height, width)


class RandomRotation(GeometricTransform):
    """With probability p, rotate by an angle drawn from U(-degrees, degrees) (positive =
    counter-clockwise on screen) about the centre of the bbox (SPEC §1.4).

    What runs: ``extend`` appends ``Warp.rotate(angle, center=bbox centre, expand=True)``,
    i.e. the content is rotated onto a canvas enlarged so nothing is cut; no pixels are
    touched there. The image is resampled once, after the whole chain of geometric
    transforms (alone: at once), with the replicate border, so in the paper's pipeline the
    enlarged canvas never exists as an image: the following BBoxCrop reads the rotated bbox
    (the hull of its rotated corners) from the chain and crops around it. Landmarks move
    exactly with the rotation; the sample's bbox becomes the warped box region's hull.
    Params: {"apply": bool, "angle": degrees} (the angle is drawn even when it does not
    apply, so draws stay aligned)."""

    def __init__(self, degrees: float = PAPER_ROTATION_DEGREES, p: float = PAPER_ROTATION_P):
        self.degrees = check_positive("degrees", degrees)
        self.p = check_probability("p", p)

    @property
    def draws(self) -> bool:
        return True

    def get_params(self, sample, rng):
        # One call for both draws (cheaper than random() + uniform()), the same values: the
        # stream's next two doubles u, v, and uniform's low + (high - low) * v.
        u, v = rng.random(2).tolist()
        low, high = -self.degrees, self.degrees
        return {"apply": u < self.p, "angle": low + (high - low) * v}

    def extend(self, warp, sample, params):
        if not params["apply"]:
            return warp
        x1, y1, x2, y2 = current_bbox(warp, sample["bbox"]).tolist()
        return warp.rotate(params["angle"], center=((x1 + x2) / 2, (y1 + y2) / 2), expand=True)


class BBoxCrop(GeometricTransform):
    """Crop to the bbox grown by ``margin`` (a fraction of its width / height on each side).

    The window starts at (x1 - margin*(x2-x1), y1 - margin*(y2-y1)) (sub-pixel allowed) and
    is round((x2 - x1)*(1 + 2*margin)) + 1 px wide (same for the height); parts outside the
    image replicate its border. The bbox is the one the chain so far has moved
    (:func:`current_bbox`): after a rotation, the hull of the rotated box.
    """

    def __init__(self, margin: float = 0.0):
        self.margin = check_non_negative("margin", margin)

    def window(self, bbox: np.ndarray) -> tuple[float, float, int, int]:
        """(x0, y0, width, height) of the crop for ``bbox``."""
        x1, y1, x2, y2 = np.asarray(bbox, dtype=np.float64).tolist()
        width = max(1, round((x2 - x1) * (1 + 2 * self.margin)) + 1)
        height = max(1, round((y2 - y1) * (1 + 2 * self.margin)) + 1)
        return x1 - self.margin * (x2 - x1), y1 - self.margin * (y2 - y1), width, height

    def extend(self, warp, sample, params):
        return warp.crop(*self.window(current_bbox(warp, sample["bbox"])))


class Resize(GeometricTransform):
    """Resize to ``size`` x ``size`` px (or (width, height)); aspect not kept; cv2.resize's
    pixel-centre convention (``Warp.resize``)."""

    def __init__(self, size: int | tuple[int, int] = 224):
        pair = (size, size) if not isinstance(size, tuple | list) else tuple(size)
        if len(pair) != 2:
            raise ValueError(f"size must be an int or (width, height), got {size!r}")
        self.size = tuple(check_int("size", s, 1) for s in pair)

    def extend(self, warp, sample, params):
        return warp.resize(self.size[1], self.size[0])


class ElasticWarp(GeometricTransform):
    """The paper's elastic warp (SPEC §1.1-1.2) with probability p: ``extend`` appends
    ``Warp.elastic(n_points, alpha, sigma, seed)`` with a seed drawn from the rng (the field
    of ``elasticwarp.ElasticField.sample`` with that seed) on the current grid.

    ``alpha`` and ``sigma`` are in pixels of the grid the warp acts on (224 px after the
    paper's crop/resize). Landmarks go through the field's inverse (``method`` "exact" or
    "paper"); one whose content leaves the frame loses visible and in_picture. Pixels the
    field pulls from beyond the crop come from the decoded image (one resampling), beyond
    the picture from the replicate border.
    """

    def __init__(
        self,
        p: float = PAPER_EW_P,
        n_points: int = PAPER_EW_POINTS,
        alpha: float = PAPER_EW_ALPHA,
        sigma: float = PAPER_EW_SIGMA,
        method: str = "exact",
    ):
        self.p = check_probability("p", p)
        self.n_points = check_int("n_points", n_points, 0)
        self.alpha = check_number("alpha", alpha)
        self.sigma = check_positive("sigma", sigma)
        self.method = check_choice("method", method, elasticwarp.METHODS)

    @property
    def draws(self) -> bool:
        return True

    def get_params(self, sample, rng):
        applied = bool(rng.random() < self.p)
        return {"apply": applied, "seed": int(rng.integers(0, 2**SEED_BITS))}

    def extend(self, warp, sample, params):
        if not params["apply"]:
            return warp
        return warp.elastic(
            n_points=self.n_points, alpha=self.alpha, sigma=self.sigma, seed=params["seed"]
        )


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
    """Apply transforms in order with one shared rng. Every run of consecutive
    GeometricTransforms becomes ONE ``elasticwarp.Warp`` per sample (each stage appends to
    it), applied once by :meth:`GeometricTransform.warp_sample`. Params are the list of the
    stages' params (None for plain callables, which are called as ``t(sample)``)."""

    def __init__(self, transforms: Sequence):
        transforms = list(transforms)
        for t in transforms:
            if not callable(t):
                raise TypeError(f"transforms must be callables, got {t!r}")
        self.transforms = transforms
        self._runs = _geometric_runs(transforms)

    @property
    def draws(self) -> bool:
        return any(t.draws for t in self.transforms if isinstance(t, Transform))

    def get_params(self, sample, rng):
        stages = [
            t.get_params(sample, rng) if isinstance(t, Transform) else None for t in self.transforms
        ]
        return {"apply": True, "stages": stages}

    def _apply(self, sample, params):
        stages = params["stages"]
        if len(stages) != len(self.transforms):
            raise ValueError(f"params has {len(stages)} stages, the Compose {len(self)}")
        for start, stop, method in self._runs:
            if method is None:
                t, p = self.transforms[start], stages[start]
                sample = t(sample) if p is None else t.apply(sample, p)
                continue
            warp = identity_warp(sample)
            for t, p in zip(self.transforms[start:stop], stages[start:stop], strict=True):
                if p.get("apply", True):
                    warp = t.extend(warp, sample, p)
            sample = GeometricTransform.warp_sample(sample, warp, method)
        return sample

    def __len__(self) -> int:
        return len(self.transforms)


def _geometric_runs(transforms: list) -> list[tuple[int, int, str | None]]:
    """(start, stop, method) per run of consecutive GeometricTransforms (method: their
    landmark recovery), (i, i + 1, None) for every other transform."""
    runs: list[tuple[int, int, str | None]] = []
    i = 0
    while i < len(transforms):
        if not isinstance(transforms[i], GeometricTransform):
            runs.append((i, i + 1, None))
            i += 1
            continue
        stop = i
        while stop < len(transforms) and isinstance(transforms[stop], GeometricTransform):
            stop += 1
        methods = {t.method for t in transforms[i:stop] if isinstance(t, ElasticWarp)}
        if len(methods) > 1:
            raise ValueError(f"elastic warps of one chain need one method, got {sorted(methods)}")
        runs.append((i, stop, methods.pop() if methods else "exact"))
        i = stop
    return runs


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
) -> Compose:
    """The paper's four settings: "none", "R", "EW", "R+EW" (also "R&EW").

    RandomRotation (R) -> BBoxCrop(margin) -> Resize(size) -> ElasticWarp (EW) [one Warp,
    one resampling] -> HeatmapTargets(heatmap_sigma; None = no heatmaps) -> ToTensor ->
    Normalize (ImageNet). Evaluation and prediction use "none". alpha / sigma are in pixels
    of the ``size`` image.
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
    return Compose(stages)
