"""fashionnet: the rotation-invariant fashion-landmark network of Ziegler et al. (ICARSC 2020).

``FashionNet`` and ``Predictor`` (fashionnet.predictor: landmarks and categories of camera
frames) are imported lazily so that ``import fashionnet.heatmaps`` (used by the data
transforms) does not build the model module.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"
__all__ = ["FashionNet", "Predictor", "__version__"]

if TYPE_CHECKING:
    from fashionnet.model import FashionNet
    from fashionnet.predictor import Predictor


def __getattr__(name: str) -> Any:
    if name == "FashionNet":
        from fashionnet.model import FashionNet

        return FashionNet
    if name == "Predictor":
        from fashionnet.predictor import Predictor

        return Predictor
    raise AttributeError(f"module 'fashionnet' has no attribute {name!r}")
