"""Light-Weight RefineNet decoder: chained residual pooling (CRP) and fusion (FUSE) blocks."""
from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn


def conv1x1(cin: int, cout: int, bias: bool = False) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 1, bias=bias)


def conv3x3(cin: int, cout: int, bias: bool = True, padding: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 3, padding=padding, bias=bias)


def half_size(size: Sequence[int]) -> tuple[int, int]:
    """``ceil(size / 2)`` per axis, written so that ONNX export keeps the ceiling.

    ``(n + 1) // 2`` only divides non-negative numbers, where the exporter's truncating
    division and Python's floor division agree; ``-(-n // 2)`` would export as a floor.
    """
    return (size[0] + 1) // 2, (size[1] + 1) // 2


def resize(x: torch.Tensor, size: Sequence[int], align_corners: bool = False) -> torch.Tensor:
    """Bilinearly resize ``x`` to ``size`` (H, W); a no-op when it already has that size."""
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    return F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=align_corners)


def max_pool5x5(x: torch.Tensor) -> torch.Tensor:
    """5x5 max pooling, stride 1, padding 2, computed as a 1x5 pool followed by a 5x1 pool.

    The maximum over a window is the maximum over its rows of the maxima along them, so the
    result is exactly that of ``max_pool2d(x, 5, 1, 2)``, for 10 comparisons per pixel instead
    of 25.
    """
    x = F.max_pool2d(x, (1, 5), stride=1, padding=(0, 2))
    return F.max_pool2d(x, (5, 1), stride=1, padding=(2, 0))


class CRP(nn.Module):
    """Chained residual pooling: ``top = conv1x1(maxpool5x5(top)); x = x + top``, repeated.

    No batch norm, no bias, stride-1 pooling: the block gathers context from ever larger regions
    while keeping the resolution.
    """

    def __init__(self, channels: int, stages: int = 4) -> None:
        super().__init__()
        self.convs = nn.ModuleList(conv1x1(channels, channels) for _ in range(stages))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        top = x
        for conv in self.convs:
            top = conv(max_pool5x5(top))
            x = x + top
        return x


class FUSE(nn.Module):
    """Fuse a skip connection with the deeper path: 1x1 conv each, resize the deeper one, add, act.

    Args:
        activation: applied to the sum (the authors': ReLU).
        align_corners: of the bilinear resize of the deeper path (the authors': ``True``).
    """

    def __init__(self, skip_channels: int, deep_channels: int, activation: nn.Module,
                 align_corners: bool = True) -> None:
        super().__init__()
        self.skip = conv1x1(skip_channels, skip_channels, bias=True)
        self.deep = conv1x1(deep_channels, skip_channels, bias=True)
        self.act = activation
        self.align_corners = align_corners

    def forward(self, skip: torch.Tensor, deep: torch.Tensor) -> torch.Tensor:
        deep = resize(self.deep(deep), skip.shape[-2:], self.align_corners)
        return self.act(self.skip(skip) + deep)


def activation(name: str, negative_slope: float = 0.2) -> nn.Module:
    """``"relu"`` or ``"leaky_relu"`` (with ``negative_slope``)."""
    if name == "relu":
        return nn.ReLU()
    if name == "leaky_relu":
        return nn.LeakyReLU(negative_slope)
    raise ValueError(f"activation must be 'relu' or 'leaky_relu', got {name!r}")


class LRNDecoder(nn.Module):
    """The LRN decoder from stride 32 to stride 4.

    ``adapt`` 1x1 convolutions bring the taps at strides 32, 16, 8, 4 to ``width``, ``width/2``,
    ``width/4`` and ``width/8`` channels; then ``crp(adapt32)``, and for 16, 8 and 4 in turn
    ``fuse`` with the next tap followed by ``crp``.

    Args:
        encoder_channels: channels of the taps at strides 4, 8, 16, 32.
        width: channels at stride 32 (256 in the paper).
        fuse_activation: ``"relu"`` (the authors') or ``"leaky_relu"``.
        fuse_align_corners: ``align_corners`` of FUSE's bilinear resize (the authors': ``True``).
        negative_slope: LeakyReLU slope, when ``fuse_activation="leaky_relu"``.
    """

    def __init__(self, encoder_channels: Sequence[int], width: int = 256,
                 fuse_activation: str = "relu", fuse_align_corners: bool = True,
                 negative_slope: float = 0.2) -> None:
        super().__init__()
        if len(encoder_channels) != 4:
            raise ValueError(f"LRNDecoder needs 4 encoder taps, got channels {tuple(encoder_channels)}")
        deep_first = list(encoder_channels)[::-1]  # strides 32, 16, 8, 4
        self.channels = tuple(width // 2**i for i in range(4))
        self.adapt = nn.ModuleList(conv1x1(c, w) for c, w in zip(deep_first, self.channels))
        self.crp = nn.ModuleList(CRP(w) for w in self.channels)
        self.fuse = nn.ModuleList(
            FUSE(self.channels[i], self.channels[i - 1],
                 activation(fuse_activation, negative_slope), fuse_align_corners)
            for i in range(1, 4))

    def forward(self, features: Sequence[torch.Tensor],
                refine: Sequence[Callable[[torch.Tensor], torch.Tensor]] | None = None
                ) -> torch.Tensor:
        """Decode the taps (strides 4, 8, 16, 32) to a stride-4 map of ``width/8`` channels.

        ``refine[i]``, when given, is applied right after the i-th CRP (DM-LRN's SPADE blocks).
        """
        taps = list(features)[::-1]
        x = self.crp[0](self.adapt[0](taps[0]))
        if refine is not None:
            x = refine[0](x)
        for i in range(1, 4):
            x = self.crp[i](self.fuse[i - 1](self.adapt[i](taps[i]), x))
            if refine is not None:
                x = refine[i](x)
        return x


class LRNHead(nn.Module):
    """The head of the plain LRN: two x2 upsamplings with 3x3 convolutions, down to 1 channel.

    ``up, conv 32->32, conv 32->16, up, conv 16->16, conv 16->8, conv 8->1``, LeakyReLU between
    the convolutions, no activation on the output (log depth). The upsamplings go to
    ``ceil(H / 2)`` and then to the input's H x W, so the output always has the input's size.
    """

    def __init__(self, in_channels: int = 32, negative_slope: float = 0.2,
                 align_corners: bool = False) -> None:
        super().__init__()
        c = in_channels
        act = nn.LeakyReLU(negative_slope)
        self.stage1 = nn.Sequential(conv3x3(c, c), act, conv3x3(c, c // 2), act)
        self.stage2 = nn.Sequential(conv3x3(c // 2, c // 2), act, conv3x3(c // 2, c // 4), act,
                                    conv3x3(c // 4, 1))
        self.align_corners = align_corners

    def forward(self, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        """Upsample the stride-4 map ``x`` to the input ``size`` (H, W), via stride 2."""
        x = self.stage1(resize(x, half_size(size), self.align_corners))
        return self.stage2(resize(x, size, self.align_corners))
