"""Building blocks of FashionNet: A-ORConv, orientation BatchNorm, S-ORAlign, attention units.

Orientation conventions (N = ``n_orientations``, 4 in the paper):

* An oriented feature map has ``G * N`` channels, group-major and orientation-minor:
  channel ``g * N + r`` holds orientation ``r`` of group (ARF) ``g``.
* "Rotating by 90 degrees" means ``torch.rot90(t, 1, dims=(-2, -1))``; for kernels and images
  alike. Rotated copy ``r`` of an ARF is its kernel rotated ``r`` times, with the input
  orientation axis rolled by ``+r`` (``torch.roll(w, r, dims=orientation)``).
* With these choices an :class:`ORConv2d` (stride 1, "same" padding, odd kernel) satisfies
  exactly ``f(rot90(x)) == rot90(roll(f(x), 1, dims=orientation))``: the output rotates with
  the input and every group's orientation channels roll by one (orientation ``r`` of the
  rotated response is orientation ``r - 1`` of the original). For N = 2 the copies are 180
  degrees apart and the identity holds with ``rot90(., 2)``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from fashionnet._checks import check_int, check_positive

DEFAULT_ORIENTATIONS = 4
SE_REDUCTION = 16
#: Std of the landmark head's initial weights (LandmarkBranch.init_for_targets).
HEAD_INIT_STD = 0.01
#: Largest initial mean heatmap value (LandmarkBranch.init_for_targets).
HEATMAP_PRIOR_MAX = 0.5


def _grouped(x: torch.Tensor, n_orientations: int, name: str) -> torch.Tensor:
    """View (B, G*N, H, W) as (B, G, N, H, W), validating the channel count."""
    if x.ndim != 4 or x.shape[1] % n_orientations != 0:
        raise ValueError(
            f"{name} expects (B, G*{n_orientations}, H, W) input, got {tuple(x.shape)}"
        )
    batch, channels, height, width = x.shape
    return x.reshape(batch, channels // n_orientations, n_orientations, height, width)


def _mean_over_copies(tensor: torch.Tensor, copies: int) -> torch.Tensor:
    """Identity in value, gradient divided by ``copies``.

    Placed between a shared parameter and its materialised copies, it turns the summed
    gradient of the copies into their mean (the "A" of A-ORConv). Plain tensor arithmetic,
    so torch.export and ONNX trace it as ordinary ops.
    """
    return tensor.detach() + (tensor - tensor.detach()) / copies


class ORConv2d(nn.Module):
    """2-D convolution with Active Rotating Filters, averaged gradients (A-ORConv).

    Args:
        in_channels: total input channels (a multiple of ``n_orientations`` unless
            ``first_layer``, where the input is a plain image).
        out_channels: total output channels, a multiple of ``n_orientations``.
        kernel_size, stride, padding: as :class:`torch.nn.Conv2d` (square kernel). Exact
            equivariance needs stride 1 and ``padding == kernel_size // 2`` with an odd kernel.
        bias: one bias per ARF, shared by its N copies.
        first_layer: the input has no orientation axis; the ARF weight is
            (out/N, in, 1, k, k).
        n_orientations: N, number of rotated copies (multiples of 90 degrees: 1, 2 or 4).

    The ARF has shape (out/N, in/N, N, k, k) (first layer: (out/N, in, 1, k, k)), see
    :attr:`arf`. The ``weight`` parameter stores it with the input-group and orientation axes
    merged, (out/N, in, k, k) with input channel = group * N + orientation, because PyTorch's
    ``Module.to(memory_format=torch.channels_last)`` rejects 5-D parameters. It is
    materialised as an (out, in, k, k) convolution weight (see the module docstring). The
    gradients reaching the weight and the bias are the MEAN over the N copies, not the sum.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        stride: int = 1,
        padding: int = 1,
        bias: bool = True,
        first_layer: bool = False,
        n_orientations: int = DEFAULT_ORIENTATIONS,
    ) -> None:
        super().__init__()
        check_int("in_channels", in_channels, 1)
        check_int("out_channels", out_channels, 1)
        check_int("kernel_size", kernel_size, 1)
        check_int("stride", stride, 1)
        check_int("padding", padding, 0)
        if n_orientations not in (1, 2, 4):
            raise ValueError(f"n_orientations must be 1, 2 or 4, got {n_orientations!r}")
        if out_channels % n_orientations:
            raise ValueError(
                f"out_channels must be a multiple of n_orientations={n_orientations}, "
                f"got {out_channels}"
            )
        if not first_layer and in_channels % n_orientations:
            raise ValueError(
                f"in_channels must be a multiple of n_orientations={n_orientations} "
                f"(or first_layer=True), got {in_channels}"
            )
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = kernel_size
        self.stride = stride
        self.padding = padding
        self.first_layer = first_layer
        self.n_orientations = n_orientations
        n_arf = out_channels // n_orientations
        if first_layer:
            self.arf_shape = (n_arf, in_channels, 1, kernel_size, kernel_size)
        else:
            self.arf_shape = (
                n_arf,
                in_channels // n_orientations,
                n_orientations,
                kernel_size,
                kernel_size,
            )
        self.weight = nn.Parameter(torch.empty(n_arf, in_channels, kernel_size, kernel_size))
        self.bias = nn.Parameter(torch.empty(n_arf)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """He initialisation of the materialised layer (fan-out, ReLU), zero bias."""
        std = math.sqrt(2.0 / (self.out_channels * self.kernel_size**2))
        nn.init.normal_(self.weight, 0.0, std)
        if self.bias is not None:
            nn.init.zeros_(self.bias)

    @property
    def arf(self) -> torch.Tensor:
        """The Active Rotating Filters (out/N, in/N, N, k, k); first layer (out/N, in, 1, k, k)."""
        return self.weight.reshape(self.arf_shape)

    def materialized_weight(self) -> torch.Tensor:
        """The (out, in, k, k) weight of the N rotated copies, channel = arf * N + r."""
        arf = _mean_over_copies(self.weight, self.n_orientations).reshape(self.arf_shape)
        turns = 4 // self.n_orientations  # quarter turns between consecutive orientations
        copies = []
        for r in range(self.n_orientations):
            copy = torch.rot90(arf, r * turns, dims=(-2, -1))
            if not self.first_layer:
                copy = torch.roll(copy, r, dims=2)
            copies.append(copy)
        stacked = torch.stack(copies, dim=1)  # (out/N, N, in/N or in, N or 1, k, k)
        k = self.kernel_size
        return stacked.reshape(self.out_channels, self.in_channels, k, k)

    def materialized_bias(self) -> torch.Tensor | None:
        """The (out,) bias: each ARF's bias repeated for its N copies."""
        if self.bias is None:
            return None
        shared = _mean_over_copies(self.bias, self.n_orientations)
        return shared.repeat_interleave(self.n_orientations)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in, H, W) -> (B, out, H', W')."""
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ValueError(
                f"ORConv2d expects (B, {self.in_channels}, H, W) input, got {tuple(x.shape)}"
            )
        return F.conv2d(
            x,
            self.materialized_weight(),
            self.materialized_bias(),
            stride=self.stride,
            padding=self.padding,
        )

    def extra_repr(self) -> str:
        return (
            f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
            f"stride={self.stride}, padding={self.padding}, bias={self.bias is not None}, "
            f"first_layer={self.first_layer}, n_orientations={self.n_orientations}"
        )


class ORBatchNorm2d(nn.Module):
    """BatchNorm whose statistics and affine parameters are shared by the N orientation
    channels of each group (as ORN's ORBatchNorm), so it commutes with orientation rolls
    and spatial rotations and keeps A-ORConv stacks equivariant.

    Args:
        num_channels: total channels G * N.
        n_orientations: N.
    """

    def __init__(self, num_channels: int, n_orientations: int = DEFAULT_ORIENTATIONS) -> None:
        super().__init__()
        check_int("num_channels", num_channels, 1)
        check_int("n_orientations", n_orientations, 1)
        if num_channels % n_orientations:
            raise ValueError(
                f"num_channels must be a multiple of n_orientations={n_orientations}, "
                f"got {num_channels}"
            )
        self.n_orientations = n_orientations
        self.norm = nn.BatchNorm2d(num_channels // n_orientations)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, G*N, H, W) -> same shape."""
        grouped = _grouped(x, self.n_orientations, "ORBatchNorm2d")
        batch, groups, n, height, width = grouped.shape
        normed = self.norm(grouped.reshape(batch, groups, n * height, width))
        return normed.reshape(x.shape)


class SORAlign(nn.Module):
    """Squeeze-ORAlign: per sample and ARF group, roll the orientation channels so that the
    main orientation (argmax of the global average of the group's N channels; ties -> the
    lowest index) comes first.

    For a rotated input of an A-ORConv stack, whose features are
    ``rot90(roll(f, 1, orientation))``, the aligned features are ``rot90(align(f))``, so any
    global pooling of them is rotation invariant.
    """

    def __init__(self, n_orientations: int = DEFAULT_ORIENTATIONS) -> None:
        super().__init__()
        self.n_orientations = check_int("n_orientations", n_orientations, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, G*N, H, W) -> same shape, orientation channels rolled per (sample, group)."""
        grouped = _grouped(x, self.n_orientations, "SORAlign")
        batch, groups, n, height, width = grouped.shape
        main = grouped.mean(dim=(3, 4)).argmax(dim=2)  # (B, G)
        order = (torch.arange(n, device=x.device) + main[..., None]) % n  # (B, G, N)
        flat = grouped.reshape(batch, groups, n, height * width)
        index = order[..., None].expand(batch, groups, n, height * width)
        return torch.gather(flat, 2, index).reshape(x.shape)

    def extra_repr(self) -> str:
        return f"n_orientations={self.n_orientations}"


class ChannelAttention(nn.Module):
    """Squeeze-and-excitation: global average pool, Linear(C, C/r), ReLU, Linear(C/r, C),
    sigmoid. Returns the (B, C, 1, 1) channel weights in (0, 1)."""

    def __init__(self, channels: int, reduction: int = SE_REDUCTION) -> None:
        super().__init__()
        check_int("channels", channels, 1)
        check_int("reduction", reduction, 1)
        hidden = max(1, channels // reduction)
        self.squeeze = nn.Linear(channels, hidden)
        self.excite = nn.Linear(hidden, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, C, 1, 1)."""
        pooled = x.mean(dim=(2, 3))
        weights = torch.sigmoid(self.excite(F.relu(self.squeeze(pooled))))
        return weights[:, :, None, None]


class CategoryAttention(nn.Module):
    """U-Net category-aware spatial attention on the (B, C, h, w) features F (h, w divisible
    by 4). Channel counts at width 1 (input 224, F 28x28x512):

    1x1 conv -> 28x28x32 (e1); 4x4/2 conv -> 14x14x64 (e2); 4x4/2 conv -> 7x7x128 (e3);
    1x1 conv, 4x4/2 transposed conv -> 14x14x128 (b); 4x4/2 transposed conv on [b, e2]
    -> 28x28x64 (d); 1x1 conv on [d, e1] -> 28x28xC (linear output A_C).
    """

    def __init__(self, in_channels: int, base_channels: int = 32) -> None:
        super().__init__()
        check_int("in_channels", in_channels, 1)
        c1 = check_int("base_channels", base_channels, 1)
        c2, c3 = 2 * c1, 4 * c1
        self.reduce = nn.Conv2d(in_channels, c1, 1)
        self.down1 = nn.Conv2d(c1, c2, 4, stride=2, padding=1)
        self.down2 = nn.Conv2d(c2, c3, 4, stride=2, padding=1)
        self.bottleneck = nn.Conv2d(c3, c3, 1)
        self.up1 = nn.ConvTranspose2d(c3, c3, 4, stride=2, padding=1)
        self.up2 = nn.ConvTranspose2d(c3 + c2, c2, 4, stride=2, padding=1)
        self.project = nn.Conv2d(c2 + c1, in_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, h, w) -> (B, C, h, w)."""
        if x.ndim != 4 or x.shape[2] % 4 or x.shape[3] % 4:
            raise ValueError(
                f"CategoryAttention expects (B, C, h, w) with h, w divisible by 4, "
                f"got {tuple(x.shape)}"
            )
        e1 = F.relu(self.reduce(x))
        e2 = F.relu(self.down1(e1))
        e3 = F.relu(self.down2(e2))
        b = F.relu(self.up1(F.relu(self.bottleneck(e3))))
        d = F.relu(self.up2(torch.cat([b, e2], dim=1)))
        return self.project(torch.cat([d, e1], dim=1))


class LandmarkBranch(nn.Module):
    """Upsampling landmark branch (Liu & Lu 2018): 1x1 conv -> c0; per block two 3x3 convs
    and a 4x4 stride-2 pad-1 transposed conv (x2 resolution); 1x1 conv + sigmoid -> K maps.

    ``block_channels`` are the transposed convs' outputs; at width 1: 64 -> 32 -> 16 -> 16
    (28 -> 56 -> 112 -> 224), so F_L(4) is 224x224x16 as in the paper's Appendix A.
    """

    def __init__(
        self,
        in_channels: int,
        num_landmarks: int,
        reduced_channels: int = 64,
        block_channels: tuple[int, ...] = (32, 16, 16),
    ) -> None:
        super().__init__()
        check_int("in_channels", in_channels, 1)
        check_int("num_landmarks", num_landmarks, 1)
        channels = check_int("reduced_channels", reduced_channels, 1)
        self.reduce = nn.Conv2d(in_channels, channels, 1)
        blocks = []
        for out in block_channels:
            check_int("block_channels entry", out, 1)
            blocks.append(
                nn.Sequential(
                    nn.Conv2d(channels, channels, 3, padding=1),
                    nn.ReLU(inplace=True),
                    nn.Conv2d(channels, channels, 3, padding=1),
                    nn.ReLU(inplace=True),
                    nn.ConvTranspose2d(channels, out, 4, stride=2, padding=1),
                    nn.ReLU(inplace=True),
                )
            )
            channels = out
        self.blocks = nn.Sequential(*blocks)
        self.head = nn.Conv2d(channels, num_landmarks, 1)
        self.upsampling = 2 ** len(block_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, h, w) -> heatmaps (B, K, h * 2^blocks, w * 2^blocks) in [0, 1]."""
        return torch.sigmoid(self.head(self.blocks(F.relu(self.reduce(x)))))

    @torch.no_grad()
    def init_for_targets(self, heatmap_sigma: float, input_size: int) -> None:
        """Initialise the branch for training from scratch on Gaussian targets of
        ``heatmap_sigma`` px in ``input_size`` px maps.

        With PyTorch's default init the activations shrink about tenfold per block and every
        map starts flat at sigmoid(0) = 0.5; a short run then often settles on all-zero maps
        (whose argmax is the first pixel). Here the convolutions get Kaiming-normal weights
        (ReLU gain, zero bias) as the backbone's do, the head small weights
        (``HEAD_INIT_STD``) and the bias logit(p) with p = the mean of one target map,
        π·sigma² / input² (at most ``HEATMAP_PRIOR_MAX``): the maps start at the targets'
        background level.
        """
        check_positive("heatmap_sigma", heatmap_sigma)
        check_int("input_size", input_size, 1)
        for module in [self.reduce, *self.blocks.modules()]:
            if isinstance(module, nn.Conv2d | nn.ConvTranspose2d):
                nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
                nn.init.zeros_(module.bias)
        prior = min(HEATMAP_PRIOR_MAX, math.pi * heatmap_sigma**2 / input_size**2)
        nn.init.normal_(self.head.weight, 0.0, HEAD_INIT_STD)
        self.head.bias.fill_(math.log(prior / (1.0 - prior)))


def landmark_attention(heatmaps: torch.Tensor, factor: int) -> torch.Tensor:
    """A_L: heatmaps (B, K, H, W) max-pooled by ``factor`` to F's resolution, then the max
    over the K landmarks: (B, 1, H / factor, W / factor) in [0, 1]."""
    return F.max_pool2d(heatmaps, factor).amax(dim=1, keepdim=True)


class AttentionBranch(nn.Module):
    """The paper's factorised attention on F (B, C, h, w) given the heatmaps (B, K, H, W):

    ``A = tanh(conv1x1((A_L + A_C) * A_channel))`` in [-1, 1], shape (B, C, h, w), where A_L is
    :func:`landmark_attention` (broadcast over channels), A_C the :class:`CategoryAttention`
    U-Net and A_channel the :class:`ChannelAttention` (squeeze-and-excitation) weights.
    """

    def __init__(
        self, channels: int, unet_channels: int = 32, reduction: int = SE_REDUCTION
    ) -> None:
        super().__init__()
        self.category = CategoryAttention(channels, unet_channels)
        self.channel = ChannelAttention(channels, reduction)
        self.fuse = nn.Conv2d(channels, channels, 1)

    def forward(self, features: torch.Tensor, heatmaps: torch.Tensor) -> torch.Tensor:
        """(B, C, h, w), (B, K, H, W) with H = f * h, W = f * w -> A (B, C, h, w)."""
        factor = heatmaps.shape[-1] // features.shape[-1]
        if factor < 1 or heatmaps.shape[-2:] != (
            features.shape[-2] * factor,
            features.shape[-1] * factor,
        ):
            raise ValueError(
                "heatmaps must be an integer multiple of the features' size, got "
                f"{tuple(heatmaps.shape)} for features {tuple(features.shape)}"
            )
        spatial = landmark_attention(heatmaps, factor) + self.category(features)
        return torch.tanh(self.fuse(spatial * self.channel(features)))
