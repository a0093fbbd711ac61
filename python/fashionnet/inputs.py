"""What a run reads: the dataset root (generated synthetic garments in the cache, or a
folder), its reader format, a split opened as a dataset, the augmentation preset at the
network's input size with the paper's elastic warp rescaled to it, and the one way every
sample reaches the network: :func:`training_set` and :func:`evaluation_set` (validation,
test, ``fashionnet evaluate``, the experiment's test sets and ``fashionnet predict``) are
both an ``AugmentedDataset``, so each sample draws from its own seeded rng and goes through
one ``elasticwarp.Warp`` (fashionnet.transforms).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fashionnet import config as cfg
from fashionnet import distributed as dist
from fashionnet import transforms
from fashionnet.data import open_dataset
from fashionnet.data.labels import LANDMARK_NAMES
from fashionnet.data.synthetic import ensure_synthetic
from fashionnet.loader import AugmentedDataset
from fashionnet.vocab import PAPER_EW_ALPHA, PAPER_EW_SIGMA, PAPER_INPUT_SIZE, SYNTHETIC_SOURCE

CACHE_ENV = "FASHIONNET_CACHE"
EW_ALPHA_EXPONENT = 1.5  # see warp_parameters
#: Seed of every evaluation's AugmentedDataset (preset "none" draws nothing; the seed makes
#: the stream explicit all the same).
EVAL_SEED = 0


def default_cache_dir() -> Path:
    """Folder for generated synthetic datasets: $FASHIONNET_CACHE, else
    $XDG_CACHE_HOME/fashionnet, else ~/.cache/fashionnet."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "fashionnet"


def resolve_data_root(data: cfg.DataConfig, ctx: dist.Context) -> Path:
    """The dataset root: generated synthetic garments (one writer per node, the others wait)
    or the configured folder, which must exist."""
    if data.source != SYNTHETIC_SOURCE:
        root = Path(data.source).expanduser()
        if not root.is_dir():
            raise FileNotFoundError(f"dataset folder {str(root)!r} does not exist")
        return root
    cache = Path(data.cache_dir).expanduser() if data.cache_dir else default_cache_dir()
    root = None
    if ctx.local_rank == 0:
        root = ensure_synthetic(
            cache, data.synthetic_n, data.synthetic_style, data.synthetic_seed, data.synthetic_size
        )
    dist.barrier()
    if root is None:
        root = ensure_synthetic(
            cache, data.synthetic_n, data.synthetic_style, data.synthetic_seed, data.synthetic_size
        )
    return root


def data_format(data: cfg.DataConfig) -> str:
    """Reader format: synthetic garments are written in the DeepFashion layout."""
    return "deepfashion" if data.source == SYNTHETIC_SOURCE else data.format


def open_split(root: Path, fmt: str, split: str | None):
    """The untransformed samples of one split (None: all images); an empty one is an error
    naming root and split."""
    dataset = open_dataset(root, fmt, split)
    if len(dataset) == 0:
        raise ValueError(f"split {split!r} of {fmt} dataset {str(root)!r} has no images")
    return dataset


def warp_parameters(size: int) -> tuple[float, float]:
    """(alpha, sigma) of the elastic warp at ``size`` px: the paper's (500, 40) at 224 px,
    rescaled to warp the same relative to the image. Lengths scale by s = size / 224, so
    sigma -> s * sigma; the displacement (alpha^2 / (2 pi sigma^2) at its peak, SPEC §1.1)
    must scale by s too, which needs alpha -> s^1.5 * alpha (alpha -> s * alpha would keep
    the displacement constant in pixels: 1/s times too strong)."""
    scale = size / PAPER_INPUT_SIZE
    return PAPER_EW_ALPHA * scale**EW_ALPHA_EXPONENT, PAPER_EW_SIGMA * scale


def make_transform(aug: str, size: int, heatmap_sigma: float | None = None):
    """The ``aug`` preset at input ``size`` px (elastic warp by :func:`warp_parameters`),
    with heatmap targets of ``heatmap_sigma`` px (None: no targets, as evaluation needs
    none)."""
    alpha, sigma = warp_parameters(size)
    return transforms.preset(aug, size, alpha=alpha, sigma=sigma, heatmap_sigma=heatmap_sigma)


def training_set(dataset, aug: str, size: int, heatmap_sigma: float, seed: int):
    """``dataset``'s samples augmented by preset ``aug`` at ``size`` px with heatmap targets;
    sample i of epoch e draws from ``np.random.default_rng([seed, e, i])``."""
    return AugmentedDataset(dataset, make_transform(aug, size, heatmap_sigma), seed=seed)


def evaluation_set(dataset, size: int):
    """``dataset``'s samples as every evaluation sees them: preset "none" at ``size`` px (crop
    to the bbox and resize, one resampling), no heatmap targets, each sample with its own
    rng seeded from :data:`EVAL_SEED`."""
    return AugmentedDataset(dataset, make_transform("none", size), seed=EVAL_SEED)


def frame_sample(image: np.ndarray, bbox: np.ndarray) -> dict:
    """A sample of a picture without annotations whose bbox is ``bbox`` (x1, y1, x2, y2 frame
    pixels, checked by the caller; the full frame is ``fashionnet.boxes.full_frame``), as
    ``fashionnet.Predictor`` feeds it to :func:`evaluation_set`, which crops it as an
    annotated sample; no landmark is in the picture."""
    count = len(LANDMARK_NAMES)
    return {
        "image": image,
        "bbox": np.asarray(bbox, dtype=np.float64),
        "landmarks": np.zeros((count, 2)),
        "visible": np.zeros(count, dtype=bool),
        "in_picture": np.zeros(count, dtype=bool),
    }
