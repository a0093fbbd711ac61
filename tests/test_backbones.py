"""The EfficientNet-Lite0 backbone: the architecture against the reference package, the
ImageNet weights file and its key map, FashionNet on it (shapes, config and checkpoint
round trips, stage freezing, export, the neck's rotation equivariance) and its errors."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch

from fashionnet import FashionNet
from fashionnet import backbones as bb
from fashionnet import checkpoint as ckpt
from fashionnet import config as cfg
from fashionnet.export import OUTPUT_NAMES, export_onnx, export_program
from fashionnet.layers import ORConv2d, SORAlign
from fashionnet.runtime import build_model, model_from_checkpoint
from fashionnet.train import freeze_for_stage, set_train_mode
from fashionnet.vgg import load_vgg16_state_dict

LITE = "efficientnet-lite0"
SMALL = {"width": 0.25, "input_size": 64, "num_attributes": 20, "backbone": LITE}
HAS_REFERENCE = importlib.util.find_spec("efficientnet_lite_pytorch") is not None


@pytest.fixture(autouse=True)
def _two_threads():
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(threads)


def small_model(**kwargs) -> FashionNet:
    torch.manual_seed(0)
    return FashionNet(**{**SMALL, **kwargs}).eval()


# -- the architecture and its weights ----------------------------------------------------------


@pytest.mark.skipif(not HAS_REFERENCE, reason="efficientnet-lite-pytorch (test extra) absent")
def test_imagenet_logits_equal_the_reference_package(weights_path):
    from efficientnet_lite_pytorch import EfficientNet

    reference = EfficientNet.from_pretrained(LITE, weights_path=str(weights_path)).eval()
    ours = bb.load_lite0_weights(bb.EfficientNetLite0()).eval()
    generator = torch.Generator().manual_seed(0)
    # the reference pads as for 224 px at every size; TF "SAME" agrees on even sides
    for size in (224, 160, 256):
        x = torch.randn(2, 3, size, size, generator=generator)
        with torch.no_grad():
            expected, got = reference(x), ours(x)
        assert got.shape == (2, 1000)
        assert (got - expected).abs().max().item() <= 1e-5, size


def test_stride_two_convolutions_pad_as_tensorflow_same():
    conv = bb.ConvBN(1, 1, 3, stride=2, activation=False).eval()
    with torch.no_grad():
        conv.conv.weight.fill_(1.0)
    x = torch.ones(1, 1, 4, 4)
    with torch.no_grad():
        y = conv(x) * (1 + bb.BN_EPS) ** 0.5  # undo the eval-mode BatchNorm scaling
    # even side: no padding at the top/left, one row/column at the bottom/right
    torch.testing.assert_close(y[0, 0], torch.tensor([[9.0, 6.0], [6.0, 4.0]]))
    assert conv(torch.ones(1, 1, 5, 5)).shape[-2:] == (3, 3)


def test_key_map_names_every_parameter_once():
    keys = list(bb.EfficientNetLite0().state_dict())
    mapped = [bb.wheel_key(k) for k in keys]
    assert len(set(mapped)) == len(keys) == 296
    assert bb.wheel_key("stem.conv.weight") == "_conv_stem.weight"
    assert bb.wheel_key("blocks.3.depthwise.bn.running_var") == "_blocks.3._bn1.running_var"
    assert bb.wheel_key("head.bn.weight") == "_bn1.weight"
    assert bb.wheel_key("classifier.bias") == "_fc.bias"
    with pytest.raises(ValueError, match="blocks.0.squeeze"):
        bb.wheel_key("blocks.0.squeeze.conv.weight")


def test_the_file_maps_exactly_onto_the_module(weights_path):
    raw = torch.load(weights_path, map_location="cpu", weights_only=True)
    state = bb.read_lite0_state_dict(weights_path)
    assert len(state) == len(raw)
    for key, value in state.items():
        assert torch.equal(value, raw[bb.wheel_key(key)]), key


def test_fashionnet_parts_compose_to_the_pretrained_classifier(weights_path):
    model = FashionNet(backbone=LITE, input_size=224).eval()
    loaded = bb.load_pretrained_backbone(model, weights_path)
    lite = bb.load_lite0_weights(bb.EfficientNetLite0(), weights_path).eval()
    assert len(loaded) == 296 - 2  # everything but the ImageNet classifier
    enc, tail = model.encoder, model.conv5
    x = torch.randn(2, 3, 224, 224)
    with torch.no_grad():
        features = tail.head(tail.blocks(enc.stride16(enc.stride8(enc.stem(x)))))
        torch.testing.assert_close(features, lite.features(x), rtol=0, atol=0)


def test_build_model_initialises_from_the_wheel_and_none_starts_untrained(weights_path):
    config = cfg.from_dict({"model": {"backbone": LITE, "input_size": 64, "width": 0.25}})
    pretrained = build_model(config.model, heatmap_sigma=3.0)
    lite = bb.load_lite0_weights(bb.EfficientNetLite0(), weights_path)
    stem = pretrained.encoder.stem.conv.weight
    assert torch.equal(stem, lite.stem.conv.weight)
    scratch_config = cfg.with_overrides(config, {"model.backbone_weights": "none"})
    scratch = build_model(scratch_config.model, heatmap_sigma=3.0)
    assert not torch.equal(scratch.encoder.stem.conv.weight, stem)
    local = cfg.with_overrides(config, {"model.backbone_weights": str(weights_path)})
    assert torch.equal(build_model(local.model, heatmap_sigma=3.0).encoder.stem.conv.weight, stem)


# -- FashionNet on EfficientNet-Lite0 -----------------------------------------------------------


@pytest.mark.parametrize("rotation_invariant", [True, False])
@pytest.mark.parametrize("size", [32, 96, 224])
def test_outputs_keep_their_shapes(size, rotation_invariant):
    model = small_model(input_size=size, rotation_invariant=rotation_invariant, num_landmarks=5)
    outputs = model(torch.randn(1, 3, size, size))
    assert outputs["heatmaps"].shape == (1, 5, size, size)
    assert outputs["category"].shape == (1, 50)
    assert outputs["attributes"].shape == (1, 20)
    assert 0 <= outputs["heatmaps"].min() and outputs["heatmaps"].max() <= 1
    assert model.encoder(torch.randn(1, 3, size, size)).shape[-2:] == (size // 8, size // 8)
    assert model.flat_features == 1280
    has_oriented = any(isinstance(m, ORConv2d | SORAlign) for m in model.modules())
    assert has_oriented == rotation_invariant


def test_width_scales_the_new_parts_not_the_backbone():
    narrow, wide = small_model(width=0.25), small_model(width=1.0)
    assert narrow.feature_channels == 32 and wide.feature_channels == 128
    for name in ("stem", "stride8", "stride16"):
        a, b = getattr(narrow.encoder, name), getattr(wide.encoder, name)
        assert [p.shape for p in a.parameters()] == [p.shape for p in b.parameters()]
    assert narrow.conv5.adapter.conv.in_channels == 32


def test_config_rebuilds_the_model_and_old_configs_mean_vgg16():
    model = small_model(batch_norm=True)
    assert model.config["backbone"] == LITE
    twin = FashionNet(**model.config).eval()
    twin.load_state_dict(model.state_dict())
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        for name, value in model(x).items():
            torch.testing.assert_close(twin(x)[name], value, rtol=0, atol=0)
    legacy = {k: v for k, v in FashionNet(width=0.125, input_size=32).config.items()}
    legacy.pop("backbone")
    assert FashionNet(**legacy).backbone == "vgg16"


def test_checkpoint_round_trip(tmp_path):
    model = small_model()
    path = ckpt.save(
        {
            "model_hparams": model.config,
            "model": model.state_dict(),
            "config": cfg.Config().to_dict(),
            "stage": 1,
            "epoch": 1,
        },
        tmp_path / "best.pt",
    )
    rebuilt = model_from_checkpoint(ckpt.load(path), path).eval()
    assert isinstance(rebuilt.encoder, bb.LiteEncoder)
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        expected, got = model(x), rebuilt(x)
    for name in OUTPUT_NAMES:
        torch.testing.assert_close(got[name], expected[name], rtol=0, atol=0)


def test_stage_one_trains_the_backbone_and_stage_two_freezes_it():
    model = small_model(batch_norm=True).train()
    params = freeze_for_stage(model, 1, attributes=True)
    expected = [*model.encoder.parameters(), *model.landmark_branch.parameters()]
    assert {id(p) for p in params} == {id(p) for p in expected}
    assert any(p is model.encoder.stem.conv.weight for p in params)  # pretrained layers too

    frozen = {
        k: v.clone()
        for k, v in model.state_dict().items()
        if k.startswith(("encoder.", "landmark_branch."))
    }
    head_before = model.conv5.head.conv.weight.detach().clone()
    params = freeze_for_stage(model, 2, attributes=True)
    set_train_mode(model, 2, attributes=True)
    optimizer = torch.optim.Adam(params, lr=1e-2)
    out = model(torch.randn(4, 3, 64, 64))
    (out["category"].sum() + out["attributes"].sum()).backward()
    optimizer.step()
    after = model.state_dict()
    for key, value in frozen.items():
        assert torch.equal(after[key], value), key  # weights and BatchNorm running statistics
    assert not model.encoder.training and model.conv5.training
    assert not torch.equal(model.conv5.head.conv.weight, head_before)


def test_a_frozen_backbone_keeps_its_weights_and_statistics_in_stage_one():
    model = small_model(batch_norm=True, freeze_backbone=True)
    assert FashionNet(**model.config).encoder.frozen
    params = freeze_for_stage(model, 1, attributes=True)
    set_train_mode(model, 1, attributes=True)
    expected = [*model.encoder.neck.parameters(), *model.landmark_branch.parameters()]
    assert {id(p) for p in params} == {id(p) for p in expected}
    assert model.encoder.neck.training and not model.encoder.stride8.training
    pretrained = {
        k: v.clone()
        for k, v in model.encoder.state_dict().items()
        if k.startswith(("stem.", "stride8.", "stride16."))
    }
    neck_before = model.encoder.neck[0][0].weight.detach().clone()
    optimizer = torch.optim.Adam(params, lr=1e-2)
    model.landmark_branch(model.encoder(torch.randn(4, 3, 64, 64))).mean().backward()
    optimizer.step()
    after = model.encoder.state_dict()
    for key, value in pretrained.items():
        assert torch.equal(after[key], value), key  # weights and BatchNorm running statistics
    assert not torch.equal(model.encoder.neck[0][0].weight, neck_before)


def test_exported_program_and_onnx_match_eager(tmp_path):
    model = small_model(input_size=64, num_categories=5, num_attributes=7)
    x = torch.randn(3, 3, 64, 64)
    with torch.no_grad():
        expected = [model(x)[name] for name in OUTPUT_NAMES]
    program = export_program(model)
    for value, reference in zip(program.module()(x), expected, strict=True):
        torch.testing.assert_close(value, reference, rtol=1e-5, atol=1e-6)
    onnx = pytest.importorskip("onnx")
    from onnx.reference import ReferenceEvaluator

    path = export_onnx(model, tmp_path / "lite.onnx")
    got = ReferenceEvaluator(onnx.load(str(path))).run(None, {"image": x.numpy()})
    for value, reference in zip(got, expected, strict=True):
        np.testing.assert_allclose(value, reference.numpy(), rtol=1e-4, atol=1e-5)


def test_channels_last_and_bf16_autocast_match_the_reference_run():
    """What training on a GPU uses (AMP, channels_last), checked on the CPU."""
    model = small_model()
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        reference = model(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            mixed = model(x)
        model_cl = model.to(memory_format=torch.channels_last)
        nhwc = model_cl(x.to(memory_format=torch.channels_last))
    for name, value in reference.items():
        torch.testing.assert_close(nhwc[name], value, rtol=1e-4, atol=1e-5)
        got = mixed[name].float()
        assert torch.isfinite(got).all()
        assert (got - value).abs().max().item() <= 0.05 * value.abs().max().item() + 0.02


# -- what is rotation invariant ----------------------------------------------------------------


LATERAL = bb.STRIDE8_CHANNELS + bb.STRIDE16_CHANNELS


def _rot(t: torch.Tensor, turns: int = 1) -> torch.Tensor:
    return torch.rot90(t, turns, (-2, -1))


@pytest.mark.parametrize("training", [False, True])
@pytest.mark.parametrize("batch_norm", [False, True])
def test_paper_features_turn_with_the_image_exactly(batch_norm, training):
    """F(rot x) == rot F(x), so GAP(F) is invariant: the pretrained layers run on the four
    turns (lifted), A-ORConvs + S-ORAlign on top. Also in training mode (BatchNorm on batch
    statistics), as stage 1 runs it."""
    model = small_model(batch_norm=batch_norm).double().train(training)
    x = torch.randn(2, 3, 64, 64, dtype=torch.float64)
    with torch.no_grad():
        f = model.encoder(x)
        for turns in (1, 2, 3):
            rotated = model.encoder(_rot(x, turns))
            assert (rotated - _rot(f, turns)).abs().max().item() <= 1e-9 * f.abs().max().item()
            pooled_gap = (rotated.mean((2, 3)) - f.mean((2, 3))).abs().max().item()
            assert pooled_gap <= 1e-9 * f.abs().max().item()


def test_lifted_features_roll_their_orientations():
    """z(rot x) == rot(roll(z(x), +1, orientation)): the convention A-ORConv layers expect."""
    encoder = small_model().double().encoder
    x = torch.randn(1, 3, 64, 64, dtype=torch.float64)
    with torch.no_grad():
        z, turned = encoder.lifted(x), encoder.lifted(_rot(x))
    assert z.shape == (1, LATERAL * 4, 8, 8)
    grouped = z.reshape(1, LATERAL, 4, 8, 8)
    expected = _rot(torch.roll(grouped, 1, dims=2)).reshape(z.shape)
    torch.testing.assert_close(turned, expected, rtol=0, atol=1e-12)
    # one pass of the pretrained layers is NOT equivariant: that is what lifting is for
    single, single_turned = encoder.lateral(x), encoder.lateral(_rot(x))
    assert (single_turned - _rot(single)).norm() > 0.05 * single.norm()


def test_the_baseline_is_not_rotation_invariant():
    """Control: plain convs on one backbone pass (the Liu & Lu variant) give features that
    do not turn with the image, so the invariance test above can fail."""
    model = small_model(rotation_invariant=False).double()
    x = torch.randn(1, 3, 64, 64, dtype=torch.float64)
    with torch.no_grad():
        f, rotated = model.encoder(x), model.encoder(_rot(x))
    assert (rotated - _rot(f)).norm() > 0.05 * f.norm()


def test_without_s_oralign_the_pooled_features_only_roll():
    """Control: before S-ORAlign a turn rolls each group's orientations, so the alignment is
    what makes the pooled features invariant."""
    model = small_model().double()
    encoder = model.encoder
    stack = encoder.neck[:-1]
    assert isinstance(encoder.neck[-1], SORAlign)
    x = torch.randn(1, 3, 64, 64, dtype=torch.float64)
    with torch.no_grad():
        f = stack(encoder.lifted(x)).mean((2, 3))
        g = stack(encoder.lifted(_rot(x))).mean((2, 3))
    rolled = torch.roll(f.reshape(1, -1, 4), 1, dims=2).reshape(f.shape)
    assert (g - f).norm() > 0.05 * f.norm()
    assert (g - rolled).abs().max().item() <= 1e-10 * f.abs().max().item()


# -- errors ------------------------------------------------------------------------------------


def test_missing_extra_names_it(monkeypatch):
    monkeypatch.setattr(bb, "WEIGHTS_PACKAGE", "no_such_efficientnet_weights_package")
    with pytest.raises(ImportError, match=r"elasticwarp\[pretrained\]"):
        bb.default_weights_path()
    config = cfg.from_dict({"model": {"backbone": LITE, "input_size": 32, "width": 0.25}})
    with pytest.raises(ImportError, match="model.backbone_weights"):
        build_model(config.model, heatmap_sigma=3.0)


def test_wrong_weights_files_are_clear_errors(tmp_path):
    model = small_model()
    with pytest.raises(ValueError, match="not found"):
        bb.load_pretrained_backbone(model, tmp_path / "missing.pth")
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="not a loadable torch state dict"):
        bb.load_pretrained_backbone(model, garbage)
    listed = tmp_path / "list.pth"
    torch.save([1, 2], listed)
    with pytest.raises(ValueError, match="holds a list"):
        bb.load_pretrained_backbone(model, listed)
    vgg = tmp_path / "vgg.pth"
    torch.save({"features.0.weight": torch.zeros(64, 3, 3, 3)}, vgg)
    with pytest.raises(ValueError, match="no key '_conv_stem.weight'"):
        bb.load_pretrained_backbone(model, vgg)
    state = {bb.wheel_key(k): v for k, v in bb.EfficientNetLite0().state_dict().items()}
    state["_fc.weight"] = torch.zeros(10, 1280)
    wrong_shape = tmp_path / "classes10.pth"
    torch.save(state, wrong_shape)
    with pytest.raises(ValueError, match=r"'_fc.weight' has shape \(10, 1280\)"):
        bb.load_pretrained_backbone(model, wrong_shape)
    state["_fc.weight"] = torch.zeros(1000, 1280)
    state["_blocks.0._se_reduce.weight"] = torch.zeros(8, 32, 1, 1)  # EfficientNet-B0
    extra = tmp_path / "b0.pth"
    torch.save(state, extra)
    with pytest.raises(ValueError, match="unexpected key '_blocks.0._se_reduce.weight'"):
        bb.load_pretrained_backbone(model, extra)


def test_backbone_arguments_and_settings_are_checked():
    with pytest.raises(ValueError, match="backbone must be one of"):
        FashionNet(backbone="resnet50")
    with pytest.raises(TypeError, match="backbone='efficientnet-lite0'"):
        bb.load_pretrained_backbone(FashionNet(width=0.125, input_size=32))
    with pytest.raises(ValueError, match="backbone='vgg16'"):
        load_vgg16_state_dict(small_model(rotation_invariant=False), "unused.pth")
    with pytest.raises(ValueError, match="model.backbone must be one of"):
        cfg.from_dict({"model": {"backbone": "vgg19"}})
    with pytest.raises(ValueError, match="model.vgg16_weights needs model.backbone"):
        cfg.from_dict({"model": {"backbone": LITE, "vgg16_weights": "vgg.pth"}})
    with pytest.raises(ValueError, match="model.backbone_weights is for"):
        cfg.from_dict({"model": {"backbone_weights": "lite0.pth"}})
    with pytest.raises(ValueError, match="model.freeze_backbone is for"):
        cfg.from_dict({"model": {"freeze_backbone": True}})
    with pytest.raises(ValueError, match="freeze_backbone needs"):
        FashionNet(freeze_backbone=True)


def test_backbone_settings_round_trip_through_toml():
    config = cfg.from_dict({"model": {"backbone": LITE, "backbone_weights": "none"}})
    assert cfg.loads(cfg.dumps(config)) == config
    assert cfg.load("paper").model.backbone == "vgg16"
    assert cfg.Config().model.backbone_weights == ""


def test_a_tiny_two_stage_run_trains_and_reloads(tmp_path):
    """build_model -> both stages -> best.pt -> model_from_checkpoint, with the wheel's
    weights when it is installed (else from scratch)."""
    from fashionnet.train import train

    weights = "" if importlib.util.find_spec(bb.WEIGHTS_PACKAGE) else cfg.NO_WEIGHTS
    config = cfg.from_dict(
        {
            "data": {"synthetic_n": 20, "synthetic_size": 64, "cache_dir": str(tmp_path / "c")},
            "model": {"backbone": LITE, "backbone_weights": weights, "width": 0.125},
            "train": {"epochs1": 1, "epochs2": 1, "batch_size": 8, "workers": 0},
        }
    )
    config = cfg.with_overrides(config, {"model.input_size": 32, "train.device": "cpu"})
    result = train(config, tmp_path / "run", progress=False, log=lambda line: None, figures=False)
    assert result.test_metrics is not None and result.test_metrics["n_images"] == 2
    best = ckpt.load(tmp_path / "run" / "best.pt")
    assert best["model_hparams"]["backbone"] == LITE
    model = model_from_checkpoint(best, tmp_path / "run" / "best.pt")
    assert isinstance(model.conv5, bb.LiteTail)
