"""elasticwarp in torchvision.transforms.v2 pipelines (SPEC §3.3): :class:`ElasticWarp`.

    from torchvision.transforms import v2
    from elasticwarp.torchvision import ElasticWarp
    pipeline = v2.Compose([v2.RandomRotation(30), ElasticWarp(p=0.5)])

Needs torch and torchvision (``pip install "elasticwarp[torchvision]"``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    import PIL.Image
    import torch
    import torchvision.transforms.v2.functional as F
    from torchvision import tv_tensors
    from torchvision.transforms import v2
except ImportError as error:  # pragma: no cover - exercised in a venv without torchvision
    raise ImportError(
        "elasticwarp.torchvision needs torch and torchvision: "
        'pip install "elasticwarp[torchvision]"'
    ) from error

from . import _validation as check
from ._augment import ElasticSettings, move_boxes, move_points, move_quads, warp_array
from ._warp import Warp

#: The accepted ``backend`` names: "auto" (the Rust kernel for CPU tensors, PIL and numpy;
#: torch grid_sample on other devices) or "grid_sample" (torch everywhere, e.g. to compare).
BACKENDS = ("auto", "grid_sample")

_TORCH_TO_NUMPY_OK = (torch.uint8, torch.uint16, torch.float32, torch.float64)
_GRID_PADDING = {"constant": "zeros", "replicate": "border", "reflect": "reflection"}
_ROTATED = (
    tv_tensors.BoundingBoxFormat.XYWHR,
    tv_tensors.BoundingBoxFormat.CXCYWHR,
    tv_tensors.BoundingBoxFormat.XYXYXYXY,
)


class ElasticWarp(v2.Transform):
    """The paper's elastic warp as a torchvision v2 transform, with probability ``p``.

    Every call draws once (with torch's RNG: ``torch.manual_seed`` replays it) a field of
    ``n_points`` Gaussian impulses (``alpha``, ``sigma`` in pixels of the input, SPEC §1.1)
    shared by every input of the call, whatever structure holds them (tuples, dicts, nested):

    * ``tv_tensors.Image`` / ``Video``, plain tensors (..., C, H, W) (batches share the draw)
      and PIL images: bilinear, dtype kept (uint8, uint16, float32, float64), ``border`` /
      ``fill`` for what comes from outside the frame;
    * ``tv_tensors.Mask``: nearest (only input labels and the fill), any dtype;
    * ``tv_tensors.KeyPoints``: moved by the exact inverse of the field (``method``); a point
      whose content left the frame becomes NaN, which ``v2.SanitizeKeyPoints`` drops;
    * ``tv_tensors.BoundingBoxes`` in every format: the axis-aligned hull of the warped box
      region (SPEC §3.1; rotated formats come back with angle 0), NaN where nothing of the
      box stays in the frame (``v2.SanitizeBoundingBoxes`` drops those).

    ``fill``: a number, one per channel (images only: masks then get 0), or a dict
    {tv_tensor type: fill} as torchvision's (types not in it get 0). CPU tensors go to the
    Rust kernel without copies when channels-last (HWC) or single-channel; contiguous CHW
    images are interleaved first (faster than plane by plane) and come back CHW. Tensors
    on other devices are resampled there by ``torch.nn.functional.grid_sample`` through
    the core's source map (align_corners=True: pixel centres at integers), and on every
    device with ``backend="grid_sample"``. All inputs of a call share one canvas size.
    """

    def __init__(
        self,
        alpha: float = 500.0,
        sigma: float = 40.0,
        n_points: int = 3,
        p: float = 1.0,
        border: str = "constant",
        fill: object = 0,
        method: str = "exact",
        *,
        backend: str = "auto",
    ) -> None:
        super().__init__()
        settings = ElasticSettings(
            alpha=alpha, sigma=sigma, n_points=n_points, p=p, border=border, method=method
        )
        self._settings = settings
        self.alpha, self.sigma, self.n_points = settings.alpha, settings.sigma, settings.n_points
        self.p, self.border, self.method = settings.p, settings.border, settings.method
        self.fill = _check_fill_arg(fill)
        self.backend = check.choice(backend, "backend", BACKENDS)

    def make_params(self, flat_inputs: list[Any]) -> dict[str, Any]:
        for inpt in flat_inputs:
            _check_rank(inpt)
        sizes = {tuple(F.get_size(inpt)) for inpt in flat_inputs}
        if len(sizes) > 1:
            raise ValueError(
                f"every input of one ElasticWarp call must have the same canvas (H, W), got "
                f"{sorted(sizes)} (image sizes and KeyPoints / BoundingBoxes canvas_size)"
            )
        applied = bool(torch.rand(1) < self.p) if self.p < 1.0 else True
        seed = int(torch.randint(0, 2**check.SEED_BITS - 1, (1,)))
        if not applied or not sizes:
            return {"warp": None}
        height, width = sizes.pop()
        return {"warp": self._settings.warp(height, width, seed)}

    def transform(self, inpt: Any, params: dict[str, Any]) -> Any:
        warp: Warp | None = params["warp"]
        if warp is None:
            return inpt
        if isinstance(inpt, tv_tensors.BoundingBoxes):
            return _boxes(warp, inpt)
        if isinstance(inpt, tv_tensors.KeyPoints):
            return _keypoints(warp, inpt, self.method)
        fill = _fill_for(self.fill, type(inpt))
        if isinstance(inpt, PIL.Image.Image):
            return _pil(warp, inpt, self.border, fill)
        if isinstance(inpt, torch.Tensor):
            nearest = isinstance(inpt, tv_tensors.Mask)
            if nearest and np.ndim(fill) != 0:
                fill = 0  # a per-channel fill is the images'
            out = _resample(warp, inpt, nearest, self.border, fill, self.backend)
            return tv_tensors.wrap(out, like=inpt) if isinstance(inpt, tv_tensors.TVTensor) else out
        return inpt


def _check_rank(inpt: Any) -> None:
    if not isinstance(inpt, torch.Tensor) or isinstance(
        inpt, (tv_tensors.BoundingBoxes, tv_tensors.KeyPoints)
    ):
        return
    if isinstance(inpt, tv_tensors.Mask):
        if inpt.ndim < 2:
            raise ValueError(f"mask must be a (..., H, W) tensor, got shape {tuple(inpt.shape)}")
    elif inpt.ndim < 3:
        raise ValueError(f"image must be a (..., C, H, W) tensor, got shape {tuple(inpt.shape)}")


def _check_fill_arg(fill: object) -> object:
    if isinstance(fill, dict):
        for key, value in fill.items():
            check.fill(value, 1 if np.ndim(value) == 0 else len(value))
            if not isinstance(key, type):
                raise TypeError(f"fill keys must be types (e.g. tv_tensors.Mask), got {key!r}")
        return dict(fill)
    check.fill(fill, 1 if np.ndim(fill) == 0 else len(fill))
    return fill


def _fill_for(fill: object, kind: type) -> object:
    if not isinstance(fill, dict):
        return fill
    for key, value in fill.items():
        if issubclass(kind, key):
            return value
    return 0


def _channel_fills(fill: object, channels: int) -> list[float]:
    values = check.fill(fill, channels)
    return values * channels if len(values) == 1 else values


# ---------------------------------------------------------------------------- images, masks


def _resample(
    warp: Warp, data: torch.Tensor, nearest: bool, border: str, fill: object, backend: str
) -> torch.Tensor:
    """(..., H, W) label maps or (..., C, H, W) images through the Warp, dtype kept."""
    _check_rank(data)
    if not nearest and data.dtype not in _TORCH_TO_NUMPY_OK:
        raise TypeError(f"image dtype must be uint8, uint16, float32 or float64, got {data.dtype}")
    if nearest and (data.is_complex() or data.dtype in (torch.float16, torch.bfloat16)):
        raise TypeError(
            f"mask dtype must be bool, an integer, float32 or float64, got {data.dtype}"
        )
    if data.device.type == "cpu" and backend == "auto":
        return _resample_cpu(warp, data.detach(), nearest, border, fill)
    return _resample_grid(warp, data, nearest, border, fill)


def _resample_cpu(
    warp: Warp, data: torch.Tensor, nearest: bool, border: str, fill: object
) -> torch.Tensor:
    out_h, out_w = warp.shape
    if not nearest and data.shape[-3] > 1:
        # The kernel reads interleaved (H, W, C) samples: a channels-last tensor in place; a
        # planar (CHW) one is interleaved first and back after (two copies, measured 6x
        # faster than resampling it plane by plane, whose kernel is not vectorised).
        channel_last = data.movedim(-3, -1)
        interleaved = channel_last.is_contiguous()
        channels = data.shape[-3]
        fills = _channel_fills(fill, channels)
        samples = channel_last.contiguous().reshape(-1, *channel_last.shape[-3:]).numpy()
        out = torch.empty((len(samples), out_h, out_w, channels), dtype=data.dtype)
        target = out.numpy()
        for index, sample in enumerate(samples):
            target[index] = warp_array(warp, sample, nearest=False, border=border, fill=fills)
        out = out.reshape(*data.shape[:-3], out_h, out_w, channels).movedim(-1, -3)
        return out if interleaved else out.contiguous()
    # Masks and single-channel images: each (H, W) plane is read in place (a copy only when
    # the tensor is not contiguous).
    channels = 1 if nearest else data.shape[-3]
    fills = _channel_fills(fill, channels)
    planes = data.contiguous().reshape(-1, *data.shape[-2:]).numpy()
    out = torch.empty((len(planes), out_h, out_w), dtype=data.dtype)
    target = out.numpy()
    for index, plane in enumerate(planes):
        plane_fill = fills[index % channels]
        target[index] = warp_array(warp, plane, nearest=nearest, border=border, fill=plane_fill)
    return out.reshape(*data.shape[:-2], out_h, out_w)


def _resample_grid(
    warp: Warp, data: torch.Tensor, nearest: bool, border: str, fill: object
) -> torch.Tensor:
    """grid_sample on the tensor's device through the core's source map (align_corners=True:
    pixel centres at integers, as the kernel); integer outputs rounded and clamped."""
    in_h, in_w = warp.input_shape
    out_h, out_w = warp.shape
    exact_in_float32 = data.dtype in (torch.bool, torch.uint8, torch.int8, torch.float32)
    compute = torch.float32 if exact_in_float32 or not nearest else torch.float64
    if data.dtype == torch.float64:
        compute = torch.float64
    sources = warp.source_map(np.float64)
    grid = np.empty_like(sources)
    grid[..., 0] = sources[..., 0] * (2.0 / max(in_w - 1, 1)) - 1.0
    grid[..., 1] = sources[..., 1] * (2.0 / max(in_h - 1, 1)) - 1.0
    grid = torch.from_numpy(grid).to(device=data.device, dtype=compute)
    channels = 1 if nearest else data.shape[-3]
    lead = data.shape[:-2] if nearest else data.shape[:-3]
    batch = data.reshape(-1, channels, in_h, in_w).to(compute)
    fills = torch.tensor(_channel_fills(fill, channels), dtype=compute, device=data.device)
    blend = border == "constant" and bool((fills != 0).any())
    if blend:  # a coverage channel: out = sampled + (1 - coverage) * fill
        batch = torch.cat([batch, torch.ones_like(batch[:, :1])], dim=1)
    sampled = torch.nn.functional.grid_sample(
        batch,
        grid.expand(len(batch), out_h, out_w, 2),
        mode="nearest" if nearest else "bilinear",
        padding_mode=_GRID_PADDING[border],
        align_corners=True,
    )
    if blend:
        coverage = sampled[:, -1:]
        sampled = sampled[:, :-1] + (1.0 - coverage) * fills.view(1, -1, 1, 1)
    if data.dtype.is_floating_point:
        out = sampled.to(data.dtype)
    elif data.dtype == torch.bool:
        out = sampled.round() != 0
    else:
        info = torch.iinfo(data.dtype)
        out = sampled.round().clamp(info.min, info.max).to(data.dtype)
    shape = (*lead, out_h, out_w) if nearest else (*lead, channels, out_h, out_w)
    return out.reshape(shape)


def _pil(warp: Warp, image: PIL.Image.Image, border: str, fill: object) -> PIL.Image.Image:
    array = np.asarray(image)
    channels = array.shape[2] if array.ndim == 3 else 1
    out = warp_array(warp, array, nearest=False, border=border, fill=_channel_fills(fill, channels))
    return PIL.Image.fromarray(out)


# ----------------------------------------------------------------------- points and boxes


def _keypoints(warp: Warp, points: tv_tensors.KeyPoints, method: str) -> tv_tensors.KeyPoints:
    flat = points.detach().reshape(-1, 2).to("cpu", torch.float64).numpy()
    moved = torch.from_numpy(move_points(warp, flat, method))
    out = moved.to(device=points.device, dtype=_float_dtype(points.dtype)).reshape(points.shape)
    return tv_tensors.wrap(out, like=points, canvas_size=warp.shape)


def _boxes(warp: Warp, boxes: tv_tensors.BoundingBoxes) -> tv_tensors.BoundingBoxes:
    fmt = boxes.format
    if fmt in _ROTATED:
        corners = F.convert_bounding_box_format(
            boxes.as_subclass(torch.Tensor), old_format=fmt, new_format="XYXYXYXY"
        )
        flat = corners.detach().reshape(-1, 4, 2).to("cpu", torch.float64).numpy()
        moved = move_quads(warp, flat)
        x1, y1, x2, y2 = moved.T
        rect = np.stack([x1, y1, x2, y1, x2, y2, x1, y2], axis=1)
        out = F.convert_bounding_box_format(
            torch.from_numpy(rect), old_format="XYXYXYXY", new_format=fmt
        )
    else:
        xyxy = F.convert_bounding_box_format(
            boxes.as_subclass(torch.Tensor), old_format=fmt, new_format="XYXY"
        )
        flat = xyxy.detach().reshape(-1, 4).to("cpu", torch.float64).numpy()
        moved = torch.from_numpy(move_boxes(warp, flat))
        out = F.convert_bounding_box_format(moved, old_format="XYXY", new_format=fmt)
    out = out.to(device=boxes.device, dtype=_float_dtype(boxes.dtype)).reshape(boxes.shape)
    return tv_tensors.wrap(out, like=boxes, canvas_size=warp.shape)


def _float_dtype(dtype: torch.dtype) -> torch.dtype:
    """Moved coordinates keep a floating dtype (integer ones become float32: NaN marks lost)."""
    return dtype if dtype.is_floating_point else torch.float32
