"""Training configs (fashionnet.config): bundled files, strict validation, overrides, TOML
round trip."""

from __future__ import annotations

import pytest

from fashionnet import config as cfg


def test_paper_config_has_the_spec_schedule():
    paper = cfg.load("paper")
    assert paper.train.lr == pytest.approx(2e-4)
    assert (paper.train.lr_step, paper.train.lr_gamma) == (5, pytest.approx(0.8))
    assert (paper.train.batch_size, paper.train.val_batch_size) == (32, 64)
    assert (paper.train.epochs1, paper.train.epochs2, paper.train.patience) == (20, 50, 5)
    assert (paper.model.input_size, paper.model.width, paper.model.kind) == (224, 1.0, "paper")


def test_small_config_is_a_cpu_sized_synthetic_run():
    small = cfg.load("small")
    assert small.data.source == "synthetic"
    assert small.model.width < 1 and small.model.input_size < 224
    assert small.model.batch_norm


def test_dumps_round_trips():
    config = cfg.with_overrides(cfg.load("small"), {"data.source": 'C:\\data "x"', "train.lr": 1})
    assert cfg.loads(cfg.dumps(config)) == config
    assert isinstance(config.train.lr, float)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[train]\nepochs = 3\n", "unknown key train.epochs"),
        ("[trian]\nseed = 1\n", r"unknown section \[trian\]"),
        ('[train]\nbatch_size = "32"\n', "train.batch_size must be int, got str '32'"),
        ("[train]\nbatch_size = 0\n", "train.batch_size must be > 0, got 0"),
        ("[train]\nseed = true\n", "train.seed must be int, got bool True"),
        ('[augment]\npreset = "R&W"\n', "augment.preset must be one of"),
        ("[model]\ninput_size = 100\n", "divisible by 32, got 100"),
        ("[model]\ndropout = 1.0\n", r"model.dropout must be in \[0, 1\)"),
        ("[train\n", "not valid TOML"),
    ],
)
def test_bad_configs_name_the_key_and_value(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as error:
        cfg.load(path)
    assert str(path) in str(error.value)


def test_missing_config_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="neither a file nor one of"):
        cfg.load(tmp_path / "nope.toml")


def test_overrides_are_validated():
    with pytest.raises(ValueError, match="unknown config key 'train.epoch'"):
        cfg.with_overrides(cfg.Config(), {"train.epoch": 1})
    with pytest.raises(ValueError, match="model.width must be > 0"):
        cfg.with_overrides(cfg.Config(), {"model.width": -1.0})


def test_differences_ignore_runtime_keys():
    a = cfg.Config()
    b = cfg.with_overrides(a, {"train.workers": 0, "train.device": "cpu", "train.seed": 3})
    assert cfg.differences(a, b) == ["train.seed: 0 != 3"]
