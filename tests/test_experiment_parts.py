"""Pieces of the ablation experiment that need no training: warp scaling, the grid, statistics,
settings checks, in-lab lookup and the command line."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

import elasticwarp
from fashionnet import FashionNet, cli, inputs, runtime
from fashionnet import config as cfg
from fashionnet import experiment as ex
from fashionnet.layers import HEAD_INIT_STD, HEATMAP_PRIOR_MAX
from fashionnet.transforms import ElasticWarp

PAPER_RELATIVE_PEAK = elasticwarp.peak_displacement(500.0, 40.0) / 224


@pytest.mark.parametrize("size", [32, 64, 96, 224, 448])
def test_warp_keeps_the_papers_displacement_relative_to_the_image(size):
    alpha, sigma = inputs.warp_parameters(size)
    assert sigma == pytest.approx(40.0 * size / 224)
    assert elasticwarp.peak_displacement(alpha, sigma) / size == pytest.approx(PAPER_RELATIVE_PEAK)
    assert ex.warp_summary(size)["peak_relative"] == pytest.approx(PAPER_RELATIVE_PEAK)
    stages = [
        t for t in inputs.make_transform("R+EW", size, 2.0).transforms
        if isinstance(t, ElasticWarp)
    ]  # fmt: skip
    assert len(stages) == 1
    assert (stages[0].alpha, stages[0].sigma) == pytest.approx((alpha, sigma))


def test_warp_at_224_is_the_papers():
    assert inputs.warp_parameters(224) == pytest.approx((500.0, 40.0))


def test_built_models_start_at_the_target_background():
    model = runtime.build_model(cfg.ModelConfig(width=0.125, input_size=32), 4.0)
    prior = math.pi * 4.0**2 / 32**2
    start = torch.sigmoid(model.landmark_branch.head.bias.detach()).tolist()
    assert start == pytest.approx([prior] * 8)


def test_landmark_branch_init_for_targets():
    torch.manual_seed(0)
    model = FashionNet(width=0.125, input_size=64, batch_norm=True)
    x = torch.randn(4, 3, 64, 64)
    with torch.no_grad():
        before = model(x)["heatmaps"].mean().item()
        model.landmark_branch.init_for_targets(8.0, 64)
        after = model(x)["heatmaps"].mean().item()
    assert before == pytest.approx(0.5, abs=0.1)
    assert after == pytest.approx(math.pi * 64 / 64**2, rel=0.1)
    branch = model.landmark_branch
    assert branch.head.weight.std().item() == pytest.approx(HEAD_INIT_STD, rel=0.3)
    conv = branch.blocks[0][0]
    fan_in = conv.weight[0].numel()
    assert conv.weight.std().item() == pytest.approx(math.sqrt(2 / fan_in), rel=0.2)
    assert not conv.bias.any()
    # a huge sigma saturates at the cap instead of logit(>= 1)
    branch.init_for_targets(1e3, 64)
    assert torch.sigmoid(branch.head.bias).tolist() == pytest.approx([HEATMAP_PRIOR_MAX] * 8)
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match="heatmap_sigma"):
            branch.init_for_targets(bad, 64)


def test_grid_is_in_the_papers_row_order():
    cells = ex.grid(["paper", "baseline"], ["R+EW", "none", "R"], [1, 0])
    assert [c.name for c in cells] == [
        "baseline-none-s0", "baseline-none-s1", "paper-none-s0", "paper-none-s1",
        "baseline-R-s0", "baseline-R-s1", "paper-R-s0", "paper-R-s1",
        "baseline-R+EW-s0", "baseline-R+EW-s1", "paper-R+EW-s0", "paper-R+EW-s1",
    ]  # fmt: skip
    assert ex.setting_label("baseline", "R+EW") == "Liu & Lu R & EW"
    assert ex.setting_label("paper", "none") == "Ours"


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
        ex.grid(models, augs, seeds)


def test_statistic_over_seeds():
    stat = ex.statistic([0.25, None, 0.75])
    assert stat["mean"] == pytest.approx(0.5)
    assert stat["std"] == pytest.approx(math.sqrt(0.125))
    assert stat["values"] == [0.25, None, 0.75]
    assert ex.statistic([0.3]) == {"mean": 0.3, "std": None, "values": [0.3]}
    assert ex.statistic([None])["mean"] is None


def test_settings_are_validated():
    with pytest.raises(ValueError, match="robotic_n"):
        dataclasses.replace(ex.QUICK, robotic_n=0)
    with pytest.raises(ValueError, match="input_size"):
        dataclasses.replace(ex.QUICK, input_size=33)
    with pytest.raises(ValueError, match="synthetic_n"):
        dataclasses.replace(ex.QUICK, synthetic_n=3)


def test_training_config_of_a_cell(tmp_path):
    config = ex.DEFAULT.training_config(ex.Cell("baseline", "EW", 3), tmp_path, "cpu", 0)
    assert config.model.kind == "baseline" and config.augment.preset == "EW"
    assert config.train.seed == 3 and config.data.synthetic_style == "upright"
    assert config.model.input_size == ex.DEFAULT.input_size
    assert config.data.cache_dir == str(tmp_path)


def test_settings_file_guards_the_output_folder(tmp_path):
    ex.check_settings(tmp_path, ex.QUICK)
    ex.check_settings(tmp_path, ex.QUICK)  # same settings: accepted
    with pytest.raises(ValueError, match="lr: 0.003 != 0.01"):
        ex.check_settings(tmp_path, dataclasses.replace(ex.QUICK, lr=0.01))


def test_inlab_lookup(tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="no info.csv"):
        ex.resolve_inlab(tmp_path / "missing")
    assert ex.resolve_inlab(None, use_default=False) == (
        None,
        "in-lab test skipped: disabled (--no-inlab)",
    )
    folder = tmp_path / "shared" / "data" / "inlab-sample"
    folder.mkdir(parents=True)
    (folder / "info.csv").write_text("image_name\n", encoding="utf-8")
    monkeypatch.chdir(tmp_path / "shared")  # ../shared/data/inlab-sample from here
    root, note = ex.resolve_inlab(None)
    assert root == folder.resolve() and str(folder.resolve()) in note


def test_command_line_parses_the_ablation_flags():
    args = cli.build_parser().parse_args(
        "experiment ablation --quick --out OUT --inlab IN --seeds 0 1 --models paper "
        "--augs R EW --device cpu".split()
    )
    assert args.func is ex._ablation
    assert (args.quick, args.out, args.inlab, args.seeds) == (True, "OUT", "IN", [0, 1])
    assert (args.models, args.augs, args.device) == (["paper"], ["R", "EW"], "cpu")
    defaults = cli.build_parser().parse_args(["experiment", "ablation"])
    assert defaults.models == list(ex.MODELS) and defaults.augs == list(ex.AUGS)
    assert not defaults.quick and defaults.seeds is None


def test_command_line_rejects_unknown_choices(capsys):
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["experiment", "ablation", "--augs", "flip"])
    assert "invalid choice: 'flip'" in capsys.readouterr().err
