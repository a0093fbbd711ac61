"""Type stubs of the Rust extension ``elasticwarp._core`` (private; use ``elasticwarp``)."""

import numpy as np
import numpy.typing as npt

class Field:
    """Immutable displacement field (dx, dy) on an H x W grid, with its impulses."""

    @staticmethod
    def sample(
        height: int, width: int, n_points: int, alpha: float, sigma: float, seed: int
    ) -> Field: ...
    @staticmethod
    def from_impulses(
        height: int,
        width: int,
        points: npt.NDArray[np.float64],
        values: npt.NDArray[np.float64],
        alpha: float,
        sigma: float,
    ) -> Field: ...
    @staticmethod
    def from_arrays(dx: npt.NDArray[np.float32], dy: npt.NDArray[np.float32]) -> Field: ...
    @property
    def height(self) -> int: ...
    @property
    def width(self) -> int: ...
    @property
    def bound(self) -> tuple[float, float]: ...
    def dx(self) -> npt.NDArray[np.float32]: ...
    def dy(self) -> npt.NDArray[np.float32]: ...
    def points(self) -> npt.NDArray[np.float64]: ...
    def values(self) -> npt.NDArray[np.float64]: ...
    def warp_image(self, image: np.ndarray, border: str, fill: list[float]) -> np.ndarray: ...
    def warp_image_unstored(
        self, image: np.ndarray, border: str, fill: list[float]
    ) -> np.ndarray: ...
    def warp_landmarks(
        self,
        landmarks: npt.NDArray[np.float64],
        visible: npt.NDArray[np.bool_] | None,
        method: str,
        n_candidates: int,
        max_residual: float,
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]: ...

class Chain:
    """Immutable chain of affine and elastic stages on an H x W input."""

    def __init__(self, height: int, width: int) -> None: ...
    @property
    def shape(self) -> tuple[int, int]: ...
    @property
    def input_shape(self) -> tuple[int, int]: ...
    @property
    def n_stages(self) -> int: ...
    def affine(self, matrix: list[float], out_shape: tuple[int, int] | None) -> Chain: ...
    def rotate(
        self, angle_deg: float, center: tuple[float, float] | None, expand: bool
    ) -> Chain: ...
    def crop(self, x: float, y: float, width: int, height: int) -> Chain: ...
    def resize(self, height: int, width: int) -> Chain: ...
    def elastic(self, field: Field) -> Chain: ...
    def apply_image(
        self,
        image: np.ndarray,
        border: str,
        fill: list[float],
        interpolation: str,
        antialias: bool,
    ) -> np.ndarray: ...
    def apply_points(
        self,
        points: npt.NDArray[np.float64],
        visible: npt.NDArray[np.bool_] | None,
        method: str,
        n_candidates: int,
        max_residual: float,
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]: ...
    def apply_boxes(
        self, boxes: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]: ...
    def source_map(self) -> npt.NDArray[np.float64]: ...

ANTIALIAS_SHRINK: float
MIN_PARALLEL_NS: float
MAX_IMPULSE_WORK: int
MAX_CENTER_DISTANCE: float

def warp_batch(
    images: list[np.ndarray],
    landmarks: list[npt.NDArray[np.float64] | None],
    visible: list[npt.NDArray[np.bool_] | None],
    seeds: list[int],
    fills: list[list[float]],
    n_points: int,
    alpha: float,
    sigma: float,
    border: str,
    method: str,
    n_candidates: int,
    max_residual: float,
) -> list[
    tuple[np.ndarray, npt.NDArray[np.float64] | None, npt.NDArray[np.bool_] | None, Field]
]: ...
def rotate_image(
    image: np.ndarray,
    landmarks: npt.NDArray[np.float64] | None,
    bbox: npt.NDArray[np.float64] | None,
    angle_deg: float,
    center: tuple[float, float] | None,
    expand: bool,
    border: str,
    fill: list[float],
) -> tuple[
    np.ndarray,
    npt.NDArray[np.float64] | None,
    npt.NDArray[np.float64] | None,
    npt.NDArray[np.float64],
]: ...
def set_num_threads(n: int) -> None: ...
def get_num_threads() -> int: ...
def _reset_after_fork() -> None: ...
