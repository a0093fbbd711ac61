"""Layers (fashionnet.layers): A-ORConv equivariance and averaged gradients, ORBatchNorm,
S-ORAlign, attention units, the landmark branch's initialisation for its targets."""

import math

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from fashionnet import FashionNet
from fashionnet.layers import (
    HEAD_INIT_STD,
    HEATMAP_PRIOR_MAX,
    AttentionBranch,
    CategoryAttention,
    ChannelAttention,
    LandmarkBranch,
    ORBatchNorm2d,
    ORConv2d,
    SORAlign,
)

EXACT = 1e-10


def rotate(x, n_orientations=4):
    """Spatial rotation by 360/N degrees (torch.rot90 convention)."""
    return torch.rot90(x, 4 // n_orientations, dims=(-2, -1))


def roll_orientations(y, n_orientations=4, shift=1):
    b, c, h, w = y.shape
    grouped = y.reshape(b, c // n_orientations, n_orientations, h, w)
    return torch.roll(grouped, shift, dims=2).reshape(b, c, h, w)


def random_bias(*layers):
    for layer in layers:
        nn.init.normal_(layer.bias)


def oriented_stack(n_orientations=4, batch_norm=False):
    torch.manual_seed(0)
    n = n_orientations
    layers = [
        ORConv2d(3, 4 * n, first_layer=True, n_orientations=n),
        ORConv2d(4 * n, 3 * n, n_orientations=n),
        ORConv2d(3 * n, 2 * n, kernel_size=5, padding=2, n_orientations=n),
    ]
    random_bias(*layers)
    modules = []
    for layer in layers:
        modules.append(layer)
        if batch_norm:
            norm = ORBatchNorm2d(layer.out_channels, n)
            nn.init.normal_(norm.norm.weight)
            nn.init.normal_(norm.norm.bias)
            norm.norm.running_mean.normal_()
            norm.norm.running_var.uniform_(0.5, 2.0)
            modules.append(norm)
        modules.append(nn.ReLU())
    return nn.Sequential(*modules).double().eval()


@pytest.mark.parametrize("n_orientations", [4, 2])
@pytest.mark.parametrize("batch_norm", [False, True])
def test_stack_is_exactly_equivariant(n_orientations, batch_norm):
    stack = oriented_stack(n_orientations, batch_norm)
    x = torch.randn(2, 3, 12, 12, dtype=torch.float64)
    with torch.no_grad():
        y = stack(x)
        y_rotated_input = stack(rotate(x, n_orientations))
    expected = rotate(roll_orientations(y, n_orientations), n_orientations)
    assert (y_rotated_input - expected).abs().max().item() <= EXACT
    # the roll is needed: without it the identity fails
    assert (y_rotated_input - rotate(y, n_orientations)).abs().max().item() > 1e-3


def test_first_layer_is_exactly_equivariant():
    torch.manual_seed(1)
    layer = ORConv2d(3, 8, first_layer=True).double()
    random_bias(layer)
    x = torch.randn(1, 3, 9, 9, dtype=torch.float64)
    with torch.no_grad():
        y = layer(x)
        for turns in range(1, 4):
            y_turned = layer(torch.rot90(x, turns, dims=(-2, -1)))
            expected = torch.rot90(roll_orientations(y, shift=turns), turns, dims=(-2, -1))
            assert (y_turned - expected).abs().max().item() <= EXACT


def test_orconv_holds_a_quarter_of_the_parameters():
    oriented = ORConv2d(64, 128)
    plain = nn.Conv2d(64, 128, 3, padding=1)
    count = sum(p.numel() for p in oriented.parameters())
    assert count * 4 == sum(p.numel() for p in plain.parameters())
    assert oriented.arf.shape == (32, 16, 4, 3, 3)
    assert oriented.weight.shape == (32, 64, 3, 3)
    assert ORConv2d(3, 64, first_layer=True).arf.shape == (16, 3, 1, 3, 3)
    assert oriented.materialized_weight().shape == (128, 64, 3, 3)


def hand_built_weight(layer):
    """The (out, in, k, k) weight built entry by entry from the ARF, independently."""
    n = layer.n_orientations
    w = layer.arf.detach()
    out = torch.zeros(layer.out_channels, layer.in_channels, layer.kernel_size, layer.kernel_size)
    out = out.to(w.dtype)
    for a in range(w.shape[0]):
        for r in range(n):
            if layer.first_layer:
                for c in range(layer.in_channels):
                    out[a * n + r, c] = torch.rot90(w[a, c, 0], r, dims=(0, 1))
            else:
                for b in range(w.shape[1]):
                    for s in range(n):
                        out[a * n + r, b * n + s] = torch.rot90(w[a, b, (s - r) % n], r, (0, 1))
    return out


@pytest.mark.parametrize("first_layer", [False, True])
def test_gradient_is_the_mean_over_the_materialised_copies(first_layer):
    torch.manual_seed(2)
    n = 4
    in_channels = 3 if first_layer else 8
    layer = ORConv2d(in_channels, 12, first_layer=first_layer).double()
    random_bias(layer)
    x = torch.randn(2, in_channels, 7, 7, dtype=torch.float64)
    upstream = torch.randn(2, 12, 7, 7, dtype=torch.float64)
    (layer(x) * upstream).sum().backward()

    expanded_weight = hand_built_weight(layer).requires_grad_()
    expanded_bias = layer.bias.detach().repeat_interleave(n).requires_grad_()
    y = F.conv2d(x, expanded_weight, expanded_bias, padding=1)
    torch.testing.assert_close(y, layer(x), rtol=0, atol=1e-12)
    (y * upstream).sum().backward()

    g = expanded_weight.grad
    expected = torch.zeros_like(layer.arf)
    for a in range(layer.arf.shape[0]):
        for r in range(n):
            if first_layer:
                for c in range(in_channels):
                    expected[a, c, 0] += torch.rot90(g[a * n + r, c], -r, (0, 1)) / n
            else:
                for b in range(layer.arf.shape[1]):
                    for s in range(n):
                        expected[a, b, (s - r) % n] += (
                            torch.rot90(g[a * n + r, b * n + s], -r, (0, 1)) / n
                        )
    arf_grad = layer.weight.grad.reshape(expected.shape)
    torch.testing.assert_close(arf_grad, expected, rtol=0, atol=1e-10)
    bias_mean = expanded_bias.grad.reshape(-1, n).mean(dim=1)
    torch.testing.assert_close(layer.bias.grad, bias_mean, rtol=0, atol=1e-10)
    # the mean, not the sum
    assert not torch.allclose(arf_grad, expected * n)


def test_sor_align_makes_pooled_features_rotation_invariant():
    stack = nn.Sequential(oriented_stack(), SORAlign()).eval()
    x = torch.randn(3, 3, 16, 16, dtype=torch.float64)
    with torch.no_grad():
        aligned = stack(x)
        aligned_rotated = stack(rotate(x))
    assert (aligned_rotated - rotate(aligned)).abs().max().item() <= EXACT
    pooled = aligned.mean(dim=(2, 3))
    assert (aligned_rotated.mean(dim=(2, 3)) - pooled).abs().max().item() <= EXACT
    # without alignment the pooled features of the rotated input are permuted
    unaligned = stack[0]
    with torch.no_grad():
        raw = unaligned(x).mean(dim=(2, 3))
        raw_rotated = unaligned(rotate(x)).mean(dim=(2, 3))
    assert (raw - raw_rotated).abs().max().item() > 1e-3


def test_sor_align_puts_the_main_orientation_first():
    x = torch.zeros(1, 8, 2, 2)
    x[0, 2] = 5.0  # group 0, orientation 2 is the strongest
    x[0, 3] = 1.0
    x[0, 7] = 3.0  # group 1, orientation 3
    out = SORAlign()(x)
    assert out[0, :4, 0, 0].tolist() == [5.0, 1.0, 0.0, 0.0]
    assert out[0, 4:, 0, 0].tolist() == [3.0, 0.0, 0.0, 0.0]


def test_or_batch_norm_shares_statistics_across_orientations():
    norm = ORBatchNorm2d(8)
    assert norm.norm.num_features == 2
    x = torch.randn(4, 8, 5, 5) * 3 + 1
    y = norm.train()(x)
    grouped = y.reshape(4, 2, 4, 5, 5)
    torch.testing.assert_close(grouped.mean(dim=(0, 2, 3, 4)), torch.zeros(2), atol=1e-5, rtol=0)


def test_attention_units_shapes_and_ranges():
    features = torch.randn(2, 64, 8, 8)
    heatmaps = torch.rand(2, 8, 64, 64)
    assert ChannelAttention(64).squeeze.out_features == 4
    channel = ChannelAttention(64)(features)
    assert channel.shape == (2, 64, 1, 1)
    assert ((channel > 0) & (channel < 1)).all()
    assert CategoryAttention(64, 4)(features).shape == (2, 64, 8, 8)
    attention = AttentionBranch(64, 4)(features, heatmaps)
    assert attention.shape == (2, 64, 8, 8)
    assert attention.abs().max() <= 1.0
    maps = LandmarkBranch(64, 8, 8, (4, 4, 4))(features)
    assert maps.shape == (2, 8, 64, 64)
    assert ((maps >= 0) & (maps <= 1)).all()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"in_channels": 6, "out_channels": 8}, "in_channels"),
        ({"in_channels": 8, "out_channels": 6}, "out_channels"),
        ({"in_channels": 8, "out_channels": 8, "n_orientations": 3}, "n_orientations"),
        ({"in_channels": 8, "out_channels": 8, "padding": -1}, "padding"),
    ],
)
def test_orconv_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ORConv2d(**kwargs)


def test_orconv_and_align_reject_bad_inputs():
    with pytest.raises(ValueError, match="ORConv2d"):
        ORConv2d(8, 8)(torch.zeros(1, 4, 5, 5))
    with pytest.raises(ValueError, match="SORAlign"):
        SORAlign()(torch.zeros(1, 6, 5, 5))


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
