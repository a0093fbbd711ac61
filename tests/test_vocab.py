"""Every vocabulary has one home (fashionnet.vocab): its users take it from there, and no
other module spells its values out again."""

from __future__ import annotations

from pathlib import Path

import pytest

from fashionnet import config as cfg
from fashionnet import data, losses, transforms, vocab
from fashionnet.data import check, synthetic
from fashionnet.experiment import grid

PACKAGE_ROOT = Path(__file__).resolve().parents[1] / "python" / "fashionnet"


def test_the_users_take_the_vocabularies_from_vocab():
    assert tuple(data.READERS) == tuple(check.CHECKERS) == data.FORMATS == vocab.DATA_FORMATS
    assert synthetic.STYLES is vocab.SYNTHETIC_STYLES
    assert transforms.PRESETS is vocab.PRESETS and grid.AUGS is vocab.PRESETS
    assert sorted(grid.MODELS) == sorted(vocab.MODEL_KINDS)
    assert sorted(grid.PAPER_AUG_ORDER) == sorted(vocab.PRESETS)
    assert set(vocab.MODEL_LABELS) == set(vocab.MODEL_KINDS)
    assert set(vocab.PRESET_LABELS) == set(vocab.PRESETS)
    assert set(vocab.PRESET_ALIASES.values()) <= set(vocab.PRESETS)
    assert cfg.TrainConfig().heatmap_sigma == vocab.DEFAULT_HEATMAP_SIGMA
    assert losses.FashionNetLoss().heatmap_sigma == vocab.DEFAULT_HEATMAP_SIGMA
    assert transforms.HeatmapTargets().sigma == vocab.DEFAULT_HEATMAP_SIGMA
    assert transforms.Normalize().mean == vocab.IMAGENET_MEAN
    warp = transforms.ElasticWarp()
    assert (warp.alpha, warp.sigma, warp.n_points, warp.p) == (
        vocab.PAPER_EW_ALPHA, vocab.PAPER_EW_SIGMA, vocab.PAPER_EW_POINTS, vocab.PAPER_EW_P,
    )  # fmt: skip


def _spelled_out() -> list[tuple[str, str]]:
    """(name, source text) of each tuple vocabulary, as Python would write it."""
    names = ("PRESETS", "MODEL_KINDS", "DATA_FORMATS", "SYNTHETIC_STYLES", "DEVICES")
    spelled = [(name, repr(getattr(vocab, name)).replace("'", '"')) for name in names]
    return [*spelled, ("IMAGENET_MEAN", repr(vocab.IMAGENET_MEAN))]


@pytest.mark.parametrize(("name", "text"), _spelled_out())
def test_no_module_spells_a_vocabulary_out_again(name, text):
    copies = [
        str(path.relative_to(PACKAGE_ROOT))
        for path in PACKAGE_ROOT.rglob("*.py")
        if path.name != "vocab.py" and text in path.read_text(encoding="utf-8")
    ]
    assert not copies, f"{name} {text} is written out again in {copies}"
