"""Light-Weight RefineNet decoder: chained residual pooling (CRP) and fusion (FUSE) blocks."""
from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn


def conv1x1(cin: int, cout: int, bias: bool = False) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 1, bias=bias)


def conv3x3(cin: int, cout: int, bias: bool = True) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 3, padding=1, bias=bias)


def resize_to(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """Bilinearly resize ``x`` to the spatial size of ``ref`` (no-op when they already match)."""
    if x.shape[-2:] == ref.shape[-2:]:
        return x
    return F.interpolate(x, size=ref.shape[-2:], mode="bilinear", align_corners=False)


class CRP(nn.Module):
    """Chained residual pooling: ``top = conv1x1(maxpool5x5(top)); x = x + top``, repeated.

    No batch norm, no bias, stride-1 pooling: the block gathers context from ever larger regions
    while keeping the resolution.
    """

    def __init__(self, channels: int, stages: int = 4) -> None:
        super().__init__()
        self.pool = nn.MaxPool2d(5, stride=1, padding=2)
        self.convs = nn.ModuleList(conv1x1(channels, channels) for _ in range(stages))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        top = x
        for conv in self.convs:
            top = conv(self.pool(top))
            x = x + top
        return x


class FUSE(nn.Module):
    """Fuse a skip connection with the deeper path: 1x1 conv each, resize the deeper one, add."""

    def __init__(self, skip_channels: int, deep_channels: int, activation: nn.Module) -> None:
        super().__init__()
        self.skip = conv1x1(skip_channels, skip_channels, bias=True)
        self.deep = conv1x1(deep_channels, skip_channels, bias=True)
        self.act = activation

    def forward(self, skip: torch.Tensor, deep: torch.Tensor) -> torch.Tensor:
        return self.act(self.skip(skip) + resize_to(self.deep(deep), skip))


class LRNDecoder(nn.Module):
    """The LRN decoder from stride 32 to stride 4.

    ``adapt`` 1x1 convolutions bring the taps at strides 32, 16, 8, 4 to ``width``, ``width/2``,
    ``width/4`` and ``width/8`` channels; then ``crp(adapt32)``, and for 16, 8 and 4 in turn
    ``fuse`` with the next tap followed by ``crp``.

    Args:
        encoder_channels: channels of the taps at strides 4, 8, 16, 32.
        width: channels at stride 32 (256 in the paper).
        negative_slope: LeakyReLU slope of the decoder's activation (0.2).
    """

    def __init__(self, encoder_channels: Sequence[int], width: int = 256,
                 negative_slope: float = 0.2) -> None:
        super().__init__()
        if len(encoder_channels) != 4:
            raise ValueError(f"LRNDecoder needs 4 encoder taps, got channels {tuple(encoder_channels)}")
        deep_first = list(encoder_channels)[::-1]  # strides 32, 16, 8, 4
        self.channels = tuple(width // 2**i for i in range(4))
        self.adapt = nn.ModuleList(conv1x1(c, w) for c, w in zip(deep_first, self.channels))
        self.crp = nn.ModuleList(CRP(w) for w in self.channels)
        self.fuse = nn.ModuleList(
            FUSE(self.channels[i], self.channels[i - 1], nn.LeakyReLU(negative_slope))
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
    the convolutions, no activation on the output (log depth).
    """

    def __init__(self, in_channels: int = 32, negative_slope: float = 0.2) -> None:
        super().__init__()
        c = in_channels
        act = nn.LeakyReLU(negative_slope)
        self.stage1 = nn.Sequential(conv3x3(c, c), act, conv3x3(c, c // 2), act)
        self.stage2 = nn.Sequential(conv3x3(c // 2, c // 2), act, conv3x3(c // 2, c // 4), act,
                                    conv3x3(c // 4, 1))

    def forward(self, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        """Upsample the stride-4 map ``x`` to the input ``size`` (H, W), via stride 2."""
        half = (-(-size[0] // 2), -(-size[1] // 2))
        x = self.stage1(F.interpolate(x, size=half, mode="bilinear", align_corners=False))
        return self.stage2(F.interpolate(x, size=size, mode="bilinear", align_corners=False))
