"""Statistics over seeds (fashionnet.experiment.summary)."""

from __future__ import annotations

import math

import pytest

from fashionnet.experiment.summary import statistic


def test_statistic_over_seeds():
    stat = statistic([0.25, None, 0.75])
    assert stat["mean"] == pytest.approx(0.5)
    assert stat["std"] == pytest.approx(math.sqrt(0.125))
    assert stat["values"] == [0.25, None, 0.75]
    assert statistic([0.3]) == {"mean": 0.3, "std": None, "values": [0.3]}
    assert statistic([None])["mean"] is None
