"""Warp: a chain of geometric stages applied with ONE resampling (SPEC §3.1)."""

from __future__ import annotations

import numpy as np

from . import _core
from . import _validation as check
from ._field import (
    DEFAULT_ALPHA,
    DEFAULT_MAX_RESIDUAL,
    DEFAULT_N_CANDIDATES,
    DEFAULT_N_POINTS,
    DEFAULT_SIGMA,
    ElasticField,
)

#: Shrink (input pixels per output pixel along an input axis) above which ``apply_image``
#: box-reduces the region the chain reads before resampling.
ANTIALIAS_SHRINK: float = _core.ANTIALIAS_SHRINK
#: The accepted ``interpolation`` names of :meth:`Warp.apply_image`.
INTERPOLATIONS = check.INTERPOLATIONS


class Warp:
    """An immutable chain of geometric stages on an H x W input, applied with one resampling.

    ``Warp(height, width)`` is the identity; :meth:`affine`, :meth:`rotate`, :meth:`crop`,
    :meth:`resize` and :meth:`elastic` each return a new Warp with one more stage. Stages act on
    content in the order written. Coordinates are (x, y) = (column, row) pixels, pixel centres
    at integers, origin top-left; shapes are (height, width).

    :meth:`apply_image` resamples once from the original input: out(p) = in(S(p)), S the
    composition of every stage's backward map (an elastic stage's is q -> q + d(q), with d the
    bilinear interpolation of its field, replicated beyond the grid's edge). :meth:`apply_points`
    and :meth:`apply_boxes` move points and boxes with the image; :meth:`source_map` returns S.
    One Warp serves any number of images (and masks, points, boxes) of its input shape, and
    pickles: seeded elastic fields are re-evaluated bit-identically.
    """

    __slots__ = ("_core", "_stages")

    def __init__(self, height: int, width: int) -> None:
        """The identity on a ``height`` x ``width`` input."""
        height = check.side(height, "height")
        width = check.side(width, "width")
        object.__setattr__(self, "_core", _core.Chain(height, width))
        object.__setattr__(self, "_stages", ())

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("Warp is immutable: its methods return new Warps")

    def _then(self, core: _core.Chain, stage: tuple) -> Warp:
        warp = object.__new__(Warp)
        object.__setattr__(warp, "_core", core)
        object.__setattr__(warp, "_stages", (*self._stages, stage))
        return warp

    # ----------------------------------------------------------------------------- stages

    def affine(self, matrix: object, out_shape: object = None) -> Warp:
        """Appends a 2 x 3 FORWARD affine map: current (x, y, 1) -> output (x, y), onto an
        ``out_shape`` (H, W) canvas (default: the current shape). The matrix must be finite
        and invertible."""
        matrix = check.matrix(matrix)
        if out_shape is not None:
            out_shape = check.shape(out_shape, "out_shape")
        core = self._core.affine(matrix.ravel().tolist(), out_shape)
        return self._then(core, ("affine", tuple(matrix.ravel().tolist()), out_shape))

    def rotate(self, angle_deg: float, center: object = None, expand: bool = True) -> Warp:
        """Appends a rotation by ``angle_deg`` counter-clockwise on screen (the sign of
        cv2.getRotationMatrix2D) about ``center`` (x, y), default the current canvas centre
        ((W-1)/2, (H-1)/2), as :func:`elasticwarp.rotate`: ``expand=True`` enlarges the canvas
        to hold the whole rotated one (content centred), else the shape is kept."""
        angle_deg = check.real(angle_deg, "angle_deg")
        if center is not None:
            center = check.pair(center, "center")
        expand = check.boolean(expand, "expand")
        core = self._core.rotate(angle_deg, center, expand)
        return self._then(core, ("rotate", angle_deg, center, expand))

    def crop(self, x: float, y: float, width: int, height: int) -> Warp:
        """Appends a crop: output pixel (0, 0) is the current point (x, y) (floats allowed:
        sub-pixel crops); the output is ``height`` x ``width``. The window must overlap the
        current canvas; parts outside it are filled by the border mode of ``apply_image``."""
        x = check.real(x, "x")
        y = check.real(y, "y")
        width = check.side(width, "width")
        height = check.side(height, "height")
        core = self._core.crop(x, y, width, height)
        return self._then(core, ("crop", x, y, width, height))

    def resize(self, height: int, width: int) -> Warp:
        """Appends a resize to ``height`` x ``width`` with cv2.resize's pixel-centre convention:
        x_out = (x_in + 0.5) * W_out / W_in - 0.5 (same in y)."""
        height = check.side(height, "height")
        width = check.side(width, "width")
        core = self._core.resize(height, width)
        return self._then(core, ("resize", height, width))

    def elastic(
        self,
        field: ElasticField | None = None,
        *,
        n_points: int = DEFAULT_N_POINTS,
        alpha: float = DEFAULT_ALPHA,
        sigma: float = DEFAULT_SIGMA,
        seed: int | None = None,
    ) -> Warp:
        """Appends an elastic warp on the current grid: the given :class:`ElasticField` (of
        the current shape), or a field sampled as :meth:`ElasticField.sample` with
        ``n_points``, ``alpha``, ``sigma`` and ``seed`` (None: a fresh seed, kept in the
        field)."""
        if field is None:
            height, width = self.shape
            field = ElasticField.sample(
                height, width, n_points=n_points, alpha=alpha, sigma=sigma, seed=seed
            )
        else:
            if not isinstance(field, ElasticField):
                raise TypeError(
                    f"field must be an elasticwarp.ElasticField, got {type(field).__name__}"
                )
            defaults = (DEFAULT_N_POINTS, DEFAULT_ALPHA, DEFAULT_SIGMA, None)
            if (n_points, alpha, sigma, seed) != defaults:
                raise TypeError("elastic takes a field or n_points/alpha/sigma/seed, not both")
            if field.shape != self.shape:
                raise ValueError(
                    f"field shape {field.shape} does not match the current shape {self.shape}"
                )
        core = self._core.elastic(field._core)
        return self._then(core, ("elastic", field))

    # ------------------------------------------------------------------------- properties

    @property
    def shape(self) -> tuple[int, int]:
        """Output (H, W)."""
        return self._core.shape

    @property
    def input_shape(self) -> tuple[int, int]:
        """Input (H, W): the shape of the images the Warp applies to."""
        return self._core.input_shape

    @property
    def fields(self) -> tuple[ElasticField, ...]:
        """The fields of the elastic stages, in stage order."""
        return tuple(stage[1] for stage in self._stages if stage[0] == "elastic")

    def __len__(self) -> int:
        """Number of stages."""
        return len(self._stages)

    def __repr__(self) -> str:
        height, width = self.input_shape
        parts = [f"Warp({height}, {width})"]
        for kind, *args in self._stages:
            if kind == "elastic":
                field = args[0]
                described = f"seed={field.seed}, alpha={field.alpha}, sigma={field.sigma}"
                parts.append(f"elastic({described})")
            else:
                parts.append(f"{kind}({', '.join(repr(a) for a in args)})")
        return ".".join(parts)

    def __reduce__(self):
        stages = []
        for kind, *args in self._stages:
            if kind == "elastic":
                field = args[0]
                if field.seed is not None and field.alpha is not None:
                    # Replayed from its seed: the same bits, no arrays in the pickle.
                    args = [("sampled", len(field.points), field.alpha, field.sigma, field.seed)]
            stages.append((kind, *args))
        return (_rebuild, (self.input_shape, tuple(stages)))

    # ---------------------------------------------------------------------------- applying

    def apply_image(
        self,
        image: np.ndarray,
        *,
        border: str = "constant",
        fill: object = 0,
        interpolation: str = "bilinear",
        antialias: bool = True,
    ) -> np.ndarray:
        """The image resampled once through the chain: a new (H', W'[, C]) array of the same
        dtype, (H', W') = :attr:`shape`. ``image`` must have the input shape (uint8, uint16,
        float32, float64, any channel count and strides).

        ``interpolation``: "bilinear" (integer outputs rounded to nearest) or "nearest" (the
        pixel at floor(x + 0.5), floor(y + 0.5): the output holds only input values and the
        fill, for masks and label maps). ``border``/``fill`` as in
        :meth:`ElasticField.warp_image`. With ``antialias`` (bilinear only), a chain that
        shrinks by more than 2x along an input axis first box-reduces the input region it
        reads by floor(shrink) per axis, then resamples that once (no aliasing; a one-pixel
        checkerboard comes out flat).
        """
        image = check.image(image)
        if image.shape[:2] != self.input_shape:
            raise ValueError(
                f"image shape {image.shape} does not match the Warp's input (H, W) = "
                f"{self.input_shape}"
            )
        border = check.choice(border, "border", check.BORDERS)
        interpolation = check.choice(interpolation, "interpolation", check.INTERPOLATIONS)
        antialias = check.boolean(antialias, "antialias")
        channels = image.shape[2] if image.ndim == 3 else 1
        fill = check.fill(fill, channels)
        return self._core.apply_image(image, border, fill, interpolation, antialias)

    def apply_points(
        self,
        points: object,
        visible: object = None,
        *,
        method: str = "exact",
        n_candidates: int = DEFAULT_N_CANDIDATES,
        max_residual: float = DEFAULT_MAX_RESIDUAL,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Where input points (K, 2) as (x, y) land in the output: (points (K, 2) float64,
        visible (K,) bool).

        Affine stages move points exactly; an elastic stage by the inverse of its map, as
        :meth:`ElasticField.warp_landmarks` (``method`` "exact": sub-pixel preimage, or
        "paper" with ``n_candidates``). The visibility rules of SPEC §1.2 apply at every stage:
        a point becomes invisible when it is NaN or ``visible`` is False, when an elastic stage
        finds no preimage within ``max_residual`` px, or when it leaves that stage's frame
        [0, W-1] x [0, H-1] (so also the final frame). Invisible points keep their
        coordinates (NaN stays NaN).
        """
        points = check.points(points, "points", finite=False)
        visible = check.visibility(visible, len(points))
        method = check.choice(method, "method", check.METHODS)
        n_candidates = check.integer(n_candidates, "n_candidates", 1, check.MAX_CANDIDATES)
        max_residual = check.positive(max_residual, "max_residual")
        return self._core.apply_points(points, visible, method, n_candidates, max_residual)

    def apply_boxes(self, boxes: object) -> tuple[np.ndarray, np.ndarray]:
        """The image of boxes (N, 4) as (x1, y1, x2, y2) (finite, x1 <= x2, y1 <= y2, pixel
        coordinates): (boxes (N, 4) float64, valid (N,) bool).

        A box's image is the axis-aligned hull of every output pixel centre p whose source
        S(p) lies in the closed box: the whole warped region (folds and parts pushed out of
        the frame included), exact at pixel-centre resolution, inside the frame
        [0, W-1] x [0, H-1]. ``valid`` is False (and the box NaN) when no output pixel maps
        into the box.
        """
        boxes = check.boxes(boxes)
        return self._core.apply_boxes(boxes)

    def source_map(self, dtype: object = np.float32) -> np.ndarray:
        """The composed backward map: a new (H, W, 2) array holding S(p) = (x, y) in input
        pixels for every output pixel p (float32 by default, or float64), e.g. for a GPU
        ``grid_sample`` of the same chain (there normalise with align_corners=True:
        u = 2x / (W_in - 1) - 1)."""
        dtype = np.dtype(dtype)
        if dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
            raise TypeError(f"dtype must be float32 or float64, got {dtype}")
        sources = self._core.source_map()
        return sources if dtype == np.float64 else sources.astype(np.float32)


#: Arguments of each stage in a pickle (an elastic stage holds a field or a seed record).
_STAGE_ARITY = {"affine": 2, "rotate": 3, "crop": 4, "resize": 2, "elastic": 1}


def _stage(stage: object, index: int) -> tuple:
    """A pickled stage checked for its shape: (kind, *args) with a known kind and arity."""
    if not isinstance(stage, tuple) or not stage or stage[0] not in _STAGE_ARITY:
        raise ValueError(f"Warp pickle: stage {index} is not a known stage: {stage!r:.80}")
    kind, *args = stage
    if len(args) != _STAGE_ARITY[kind]:
        raise ValueError(
            f"Warp pickle: stage {index} ({kind}) has {len(args)} arguments, expected "
            f"{_STAGE_ARITY[kind]}"
        )
    field = args[0] if kind == "elastic" else None
    if isinstance(field, tuple) and (len(field) != 5 or field[0] != "sampled"):
        raise ValueError(f"Warp pickle: stage {index} has a malformed field record {field!r:.80}")
    return stage


def _rebuild(input_shape: tuple[int, int], stages: tuple) -> Warp:
    """Unpickling: replays the stages (sampled fields from their seeds); every stage is checked
    as the public method checks it."""
    if not isinstance(stages, tuple):
        raise TypeError(f"Warp pickle: stages must be a tuple, got {type(stages).__name__}")
    warp = Warp(*check.shape(input_shape, "input_shape"))
    for index, stage in enumerate(stages):
        kind, *args = _stage(stage, index)
        if kind == "affine":
            matrix, out_shape = args
            warp = warp.affine(np.reshape(matrix, (2, 3)), out_shape)
        elif kind == "rotate":
            angle_deg, center, expand = args
            warp = warp.rotate(angle_deg, center, expand)
        elif kind == "crop":
            warp = warp.crop(*args)
        elif kind == "resize":
            warp = warp.resize(*args)
        elif kind == "elastic":
            (field,) = args
            if isinstance(field, tuple):
                _, n_points, alpha, sigma, seed = field
                warp = warp.elastic(n_points=n_points, alpha=alpha, sigma=sigma, seed=seed)
            else:
                warp = warp.elastic(field)
    return warp
