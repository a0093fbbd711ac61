"""FashionNet: shapes, parameter counts, baseline flag, predict, AMP and channels_last."""

import pytest
import torch
from torch import nn

from fashionnet import FashionNet
from fashionnet.layers import ORBatchNorm2d, ORConv2d, SORAlign

VGG16_CONV_PARAMETERS = 14_714_688  # torchvision vgg16().features
SMALL = {"width": 0.125, "input_size": 64, "num_attributes": 20}


def count(module):
    return sum(p.numel() for p in module.parameters())


def small_model(**kwargs):
    torch.manual_seed(0)
    return FashionNet(**{**SMALL, **kwargs}).eval()


@pytest.fixture(scope="module")
def full_models():
    torch.manual_seed(0)
    return FashionNet(), FashionNet(rotation_invariant=False)


def test_full_size_parameter_counts(full_models):
    paper, baseline = full_models
    oriented = [m for m in paper.encoder.modules() if isinstance(m, ORConv2d)]
    plain = [m for m in baseline.encoder.modules() if isinstance(m, nn.Conv2d)]
    assert len(oriented) == len(plain) == 10
    oriented_count = sum(count(m) for m in oriented)
    plain_count = sum(count(m) for m in plain)
    print(
        f"\nFashionNet paper: {count(paper):,} parameters, baseline: {count(baseline):,}; "
        f"conv1-conv4 A-ORConv {oriented_count:,} vs plain {plain_count:,}"
    )
    assert oriented_count * 4 == plain_count
    assert count(baseline) - count(paper) == plain_count - oriented_count
    baseline_convs = plain_count + count(baseline.conv5)
    assert baseline_convs == VGG16_CONV_PARAMETERS
    assert paper.flat_features == 25088
    assert paper.category_head[1].in_features == 25088
    assert paper.category_head[1].out_features == 1024
    assert paper.attribute_head[-1].out_features == 1000
    assert paper.landmark_branch.head.in_channels == 16  # F_L(4) is 224 x 224 x 16


def test_baseline_flag_gives_plain_vgg_convs(full_models):
    paper, baseline = full_models
    assert not any(isinstance(m, (ORConv2d, SORAlign)) for m in baseline.modules())
    assert any(isinstance(m, SORAlign) for m in paper.encoder)
    widths = [m.out_channels for m in baseline.encoder.modules() if isinstance(m, nn.Conv2d)]
    assert widths == [64, 64, 128, 128, 256, 256, 256, 512, 512, 512]


def test_full_size_forward_and_backward(full_models):
    paper, _ = full_models
    paper.train()
    x = torch.randn(1, 3, 224, 224)
    outputs = paper(x)
    assert outputs["heatmaps"].shape == (1, 8, 224, 224)
    assert outputs["category"].shape == (1, 50)
    assert outputs["attributes"].shape == (1, 1000)
    heatmaps = outputs["heatmaps"]
    assert heatmaps.min() >= 0 and heatmaps.max() <= 1
    loss = heatmaps.mean() + outputs["category"].logsumexp(1).sum() + outputs["attributes"].mean()
    loss.backward()
    first = paper.encoder[0][0].weight.grad
    assert first is not None and torch.isfinite(first).all() and first.abs().sum() > 0
    assert all(p.grad is not None for p in paper.attention.parameters())


def test_small_model_outputs_and_predict():
    model = small_model(num_landmarks=5)
    x = torch.randn(2, 3, 64, 64)
    outputs = model(x)
    assert outputs["heatmaps"].shape == (2, 5, 64, 64)
    assert outputs["category"].shape == (2, 50)
    assert outputs["attributes"].shape == (2, 20)
    model.train()
    result = model.predict(x)
    assert model.training  # mode restored
    assert result["landmarks"].shape == (2, 5, 2)
    assert result["landmark_scores"].shape == (2, 5)
    assert ((result["landmarks"] >= 0) & (result["landmarks"] <= 63)).all()
    torch.testing.assert_close(result["category_probs"].sum(1), torch.ones(2))
    assert ((result["attribute_probs"] > 0) & (result["attribute_probs"] < 1)).all()
    # the coordinates are the argmax pixels of the heatmaps, (x, y) order
    flat = result["heatmaps"][0, 0].argmax()
    assert result["landmarks"][0, 0].tolist() == [float(flat % 64), float(flat // 64)]


def test_config_rebuilds_the_model():
    model = small_model(batch_norm=True, dropout=0.2)
    twin = FashionNet(**model.config)
    twin.load_state_dict(model.state_dict())
    assert model.config["batch_norm"] and model.config["dropout"] == 0.2


def test_batch_norm_option_uses_orientation_batch_norm():
    paper = small_model(batch_norm=True)
    baseline = small_model(batch_norm=True, rotation_invariant=False)
    assert sum(isinstance(m, ORBatchNorm2d) for m in paper.encoder.modules()) == 10
    assert sum(isinstance(m, nn.BatchNorm2d) for m in baseline.modules()) == 13
    assert all(m.bias is None for m in paper.encoder.modules() if isinstance(m, ORConv2d))


@pytest.mark.parametrize("batch_norm", [False, True])
def test_paper_model_features_are_rotation_invariant(batch_norm):
    model = small_model(batch_norm=batch_norm).double()
    x = torch.randn(2, 3, 64, 64, dtype=torch.float64)
    with torch.no_grad():
        pooled = model.encoder(x).mean(dim=(2, 3))
        pooled_rotated = model.encoder(torch.rot90(x, 1, (-2, -1))).mean(dim=(2, 3))
    assert (pooled - pooled_rotated).abs().max().item() <= 1e-10


def test_channels_last_matches_contiguous():
    model = small_model(width=0.25)
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        reference = model(x)
        model_cl = model.to(memory_format=torch.channels_last)
        outputs = model_cl(x.to(memory_format=torch.channels_last))
    for name, value in reference.items():
        torch.testing.assert_close(outputs[name], value, rtol=1e-4, atol=1e-5)


def test_bf16_autocast_forward_is_close():
    model = small_model(width=0.25)
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        reference = model(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            outputs = model(x)
    for name, value in reference.items():
        got = outputs[name].float()
        assert torch.isfinite(got).all()
        scale = value.abs().max().item()
        assert (got - value).abs().max().item() <= 0.05 * scale + 0.02, name


def test_backward_under_autocast_runs():
    model = small_model(width=0.25).train()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        outputs = model(torch.randn(2, 3, 64, 64))
        loss = sum(v.float().mean() for v in outputs.values())
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"input_size": 48}, ValueError, "input_size"),
        ({"input_size": 0}, ValueError, "input_size"),
        ({"width": 0.0}, ValueError, "width"),
        ({"width": "1"}, TypeError, "width"),
        ({"num_landmarks": 0}, ValueError, "num_landmarks"),
        ({"dropout": 1.0}, ValueError, "dropout"),
    ],
)
def test_bad_constructor_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        FashionNet(**{**SMALL, **kwargs})


def test_wrong_input_shape_is_rejected():
    model = small_model()
    with pytest.raises(ValueError, match=r"\(B, 3, 64, 64\)"):
        model(torch.zeros(1, 3, 32, 32))
    with pytest.raises(TypeError, match="x must be a torch tensor"):
        model([1, 2, 3])
