"""The ablation grid (fashionnet.experiment.grid): cells in the paper's row order, labels."""

from __future__ import annotations

import pytest

from fashionnet.experiment.grid import grid, setting_label


def test_grid_is_in_the_papers_row_order():
    cells = grid(["paper", "baseline"], ["R+EW", "none", "R"], [1, 0])
    assert [c.name for c in cells] == [
        "baseline-none-s0", "baseline-none-s1", "paper-none-s0", "paper-none-s1",
        "baseline-R-s0", "baseline-R-s1", "paper-R-s0", "paper-R-s1",
        "baseline-R+EW-s0", "baseline-R+EW-s1", "paper-R+EW-s0", "paper-R+EW-s1",
    ]  # fmt: skip
    assert setting_label("baseline", "R+EW") == "Liu & Lu R & EW"
    assert setting_label("paper", "none") == "Ours"


@pytest.mark.parametrize(
    ("models", "augs", "seeds", "message"),
    [
        (["resnet"], ["none"], [0], "models"),
        ([], ["none"], [0], "models"),
        (["paper"], ["flip"], [0], "augs"),
        (["paper"], ["none"], [-1], "seeds"),
        (["paper"], ["none"], [], "seeds"),
    ],
)
def test_grid_rejects_bad_selections(models, augs, seeds, message):
    with pytest.raises(ValueError, match=message):
        grid(models, augs, seeds)
