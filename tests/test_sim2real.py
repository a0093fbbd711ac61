"""The sim2real training config (configs/sim2real.toml), the "mix" synthetic style it trains
on, and the time estimate it prints before training (fashionnet.estimate)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from fashionnet import config as cfg
from fashionnet.data import held
from fashionnet.data import sample as sample_module
from fashionnet.data.check import check_dataset
from fashionnet.data.images import read_image
from fashionnet.data.synthetic import ensure_synthetic, generate, picture_styles
from fashionnet.estimate import TrainingEstimate, seconds_per_call
from fashionnet.train import train

#: Settings that make the sim2real config tiny (what it computes stays the same kind).
TINY = {
    "data.synthetic_n": 24,
    "data.synthetic_size": 64,
    "model.input_size": 32,
    "model.backbone_weights": "none",
    "train.epochs1": 1,
    "train.epochs2": 1,
    "train.batch_size": 8,
    "train.val_batch_size": 8,
    "train.workers": 0,
    "train.device": "cpu",
    "train.estimate_steps": 1,
}


def test_the_sim2real_config_loads_and_names_its_mix_and_backbone():
    config = cfg.load("sim2real")
    assert config.data.source == "synthetic" and config.data.synthetic_style == "mix-held"
    assert config.train.heatmap_loss == "bce"
    assert config.model.backbone == "efficientnet-lite0"
    assert config.model.backbone_weights == ""  # the pretrained wheel
    assert config.model.freeze_backbone and config.model.kind == "paper"
    assert config.train.estimate_steps > 0 and config.train.budget_minutes == 60
    assert cfg.loads(cfg.dumps(config)) == config


def test_the_mix_style_draws_upright_robotic_and_held_in_turn(tmp_path):
    assert picture_styles("mix", 5) == ["upright", "robotic", "held", "upright", "robotic"]
    assert picture_styles("held", 2) == ["held", "held"]
    root = generate(tmp_path / "mix", 6, "mix", seed=0, size=48)
    good, problems = check_dataset(root, "deepfashion")
    assert good == 6 and not problems
    images = sorted((root / "Img").rglob("*.jpg"))
    shapes = {int(p.stem.split("_")[1]): read_image(p).shape[:2] for p in images}
    assert {i: s[0] == s[1] for i, s in shapes.items()} == {
        0: True, 1: True, 2: False, 3: True, 4: True, 5: False
    }  # fmt: skip
    assert shapes[2] == (48, 64)  # held: 4:3 scenes


def test_the_mix_held_style_draws_three_of_five_held_and_every_category_in_each_style(tmp_path):
    # kills: a cycle whose length shares a factor with the 8 categories (a category never
    # held), the old i % 3 cycle, and a cache name that ignores the held module's version
    styles = picture_styles("mix-held", 40)
    assert styles[:5] == ["upright", "held", "robotic", "held", "held"]
    assert styles.count("held") == 24 and styles.count("upright") == styles.count("robotic") == 8
    for category in range(8):
        assert set(styles[category::8]) == {"upright", "robotic", "held"}
    root = generate(tmp_path / "mixheld", 5, "mix-held", seed=0, size=48)
    good, problems = check_dataset(root, "deepfashion")
    assert good == 5 and not problems
    shapes = {int(p.stem.split("_")[1]): read_image(p).shape[:2]
              for p in (root / "Img").rglob("*.jpg")}  # fmt: skip
    assert [shapes[i] == (48, 64) for i in range(5)] == [False, True, False, True, True]
    cached = ensure_synthetic(tmp_path / "cache", 1, "mix-held", 0, 32)
    assert f".{held.VERSION}-mix-held-n1-" in cached.name


def test_seconds_per_call_warms_up_once_then_times_the_asked_steps():
    calls = []
    seconds = seconds_per_call(calls.append, range(10), 3)
    assert calls == [0, 1, 2, 3] and seconds >= 0
    assert seconds_per_call(calls.append, [7], 3) >= 0 and calls[-1] == 7
    with pytest.raises(ValueError, match="batches"):
        seconds_per_call(calls.append, [], 3)
    with pytest.raises(ValueError, match="steps"):
        seconds_per_call(calls.append, range(3), 0)


def test_the_estimate_extrapolates_steps_to_epochs_and_checks_the_budget():
    estimate = TrainingEstimate(
        step_seconds={1: 2.0, 2: 1.0},
        eval_seconds=0.5,
        batches=100,
        val_batches=4,
        test_batches=6,
        epochs={1: 3, 2: 5},
    )
    assert estimate.stage_seconds(1) == 3 * (200 + 2)
    assert estimate.stage_seconds(2) == 5 * (100 + 2)
    assert estimate.total_seconds == 606 + 510 + 3
    assert "18.6 min" in estimate.describe()
    assert "OVER the config's budget of 15 min" in estimate.describe(15)
    assert "within the config's budget of 60 min" in estimate.describe(60)


def test_sim2real_prints_its_estimate_and_validates_on_synthetic_data_only(
    tmp_path, monkeypatch, shared_data
):
    read: list[Path] = []

    def recording(path):
        read.append(Path(path).resolve())
        return read_image(path)

    monkeypatch.setattr(sample_module, "read_image", recording)
    config = cfg.with_overrides(
        cfg.load("sim2real"), {**TINY, "data.cache_dir": str(tmp_path / "cache")}
    )
    lines: list[str] = []
    result = train(config, tmp_path / "run", progress=False, log=lines.append, figures=False)
    assert any(line.startswith("time estimate:") for line in lines)
    assert lines.index(next(x for x in lines if x.startswith("time estimate:"))) < next(
        i for i, x in enumerate(lines) if x.startswith("stage 1 epoch")
    )
    synthetic = (tmp_path / "cache").resolve()
    assert read and all(synthetic in p.parents for p in read)
    inlab = (shared_data / "inlab-sample").resolve()
    assert not any(inlab in p.parents for p in read)
    assert result.test_metrics["mean_layout"]["n_train"] > 0


def _weights(run_dir: Path) -> dict[str, torch.Tensor]:
    return torch.load(run_dir / "best.pt", weights_only=True)["model"]


def test_a_run_with_an_estimate_computes_what_it_computes_without(tmp_path):
    config = cfg.with_overrides(
        cfg.load("sim2real"),
        {**TINY, "data.cache_dir": str(tmp_path / "cache"), "train.deterministic": True},
    )
    quiet = {"progress": False, "log": lambda line: None, "figures": False}
    with_estimate = train(config, tmp_path / "a", **quiet)
    plain = cfg.with_overrides(config, {"train.estimate_steps": 0})
    without = train(plain, tmp_path / "b", **quiet)
    assert with_estimate.test_metrics == without.test_metrics
    a, b = _weights(tmp_path / "a"), _weights(tmp_path / "b")
    assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)
