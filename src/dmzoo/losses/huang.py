"""Huang et al. 2019's official training loss: L1 on depth plus boundary consistency.

The official boundary-consistency configuration (github.com/patrickwu2/Depth-Completion, MIT)
trains the depth network together with a training-only UNet (13,394,177 parameters) that maps
the predicted depth to a boundary map. Its loss is the sum, each weighted 1, of

- ``depth_L1``: ``mean |depth * valid - gt|``, the predicted depth (metres) masked to the pixels
  with ground truth, against the ground truth (0 where missing);
- ``bc_L1``: ``mean |UNet(depth) * valid - edges(gt) * valid|``, the UNet's boundary map (a
  sigmoid, in [0, 1]) against the Sobel edges of the ground truth,

both averaged over all pixels, missing ones included (they add 0). The UNet takes the unmasked
predicted depth, and its loss trains the depth network too. The UNet is a submodule of the
loss, so :class:`~dmzoo.module.DepthCompletionSystem` trains it with the model's optimiser at
the same rate (the official config trains both with Adam at 1e-4); its state dict has the
official ``UNet(1)`` keys.

The official code reads the edge target from the release's ``sobel_edge/*.png`` (8-bit, divided
by 255), whose making is not in the official code; dmzoo computes it from the ground truth
instead (:func:`sobel_edges`), an adaptation.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from dmzoo.losses.base import OutputsLoss, with_mask
from dmzoo.losses.registry import register_loss

__all__ = ["BoundaryUNet", "HuangBoundaryConsistencyLoss", "sobel_edges"]

_SOBEL_X = ((1.0, 0.0, -1.0), (2.0, 0.0, -2.0), (1.0, 0.0, -1.0))


def sobel_edges(depth: Tensor, scale: float = 1.0) -> Tensor:
    """The boundary target of a depth map (N x 1 x H x W metres, 0 = missing): the magnitude of
    its 3x3 Sobel gradients (edges replicated at the border) times ``scale``, clipped to [0, 1].

    A ramp of ``s`` metres per pixel gives ``8 s``, so at ``scale`` 1 a step of 12.5 cm or more
    is a full edge. Missing pixels count as depth 0, so holes are outlined (the loss masks the
    target to valid pixels).
    """
    kernel_x = torch.tensor(_SOBEL_X, dtype=depth.dtype, device=depth.device)
    kernels = torch.stack([kernel_x, kernel_x.t()])[:, None]
    gradients = F.conv2d(F.pad(depth, (1, 1, 1, 1), mode="replicate"), kernels)
    return (gradients.square().sum(dim=1, keepdim=True).sqrt() * scale).clamp(0.0, 1.0)


class DoubleConv(nn.Module):
    """Two 3x3 convolutions, each followed by batch norm and ReLU."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(in_channels, out_channels, 3, padding=1), nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True),
            nn.Conv2d(out_channels, out_channels, 3, padding=1), nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True))

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(x)


class InConv(nn.Module):
    """The UNet's first block at full resolution."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = DoubleConv(in_channels, out_channels)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(x)


class Down(nn.Module):
    """2x2 max pooling, then a double convolution."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.mpconv = nn.Sequential(nn.MaxPool2d(2), DoubleConv(in_channels, out_channels))

    def forward(self, x: Tensor) -> Tensor:
        return self.mpconv(x)


class Up(nn.Module):
    """Bilinear x2 upsampling (``align_corners=True``), zero padding to the skip's size (the
    odd row or column at the bottom or right), concatenation after the skip, a double convolution."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = DoubleConv(in_channels, out_channels)

    def forward(self, x: Tensor, skip: Tensor) -> Tensor:
        x = F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=True)
        rows, cols = skip.shape[-2] - x.shape[-2], skip.shape[-1] - x.shape[-1]
        x = F.pad(x, (cols // 2, cols - cols // 2, rows // 2, rows - rows // 2))
        return self.conv(torch.cat([skip, x], dim=1))


class OutConv(nn.Module):
    """A 1x1 convolution to the output channels."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(x)


class BoundaryUNet(nn.Module):
    """Huang et al.'s training-only boundary network: a 4-level UNet (64..512 channels) from
    depth (N x 1 x H x W metres) to a boundary map in [0, 1] (a sigmoid)."""

    def __init__(self, in_channels: int = 1) -> None:
        super().__init__()
        self.inc = InConv(in_channels, 64)
        self.down1, self.down2 = Down(64, 128), Down(128, 256)
        self.down3, self.down4 = Down(256, 512), Down(512, 512)
        self.up1, self.up2 = Up(1024, 256), Up(512, 128)
        self.up3, self.up4 = Up(256, 64), Up(128, 64)
        self.outc = OutConv(64, 1)

    def forward(self, x: Tensor) -> Tensor:
        x1 = self.inc(x)
        x2 = self.down1(x1)
        x3 = self.down2(x2)
        x4 = self.down3(x3)
        x = self.up1(self.down4(x4), x4)
        x = self.up4(self.up3(self.up2(x, x3), x2), x1)
        return torch.sigmoid(self.outc(x))


@register_loss("huang_boundary_consistency")
class HuangBoundaryConsistencyLoss(OutputsLoss):
    """``depth_L1 + bc_L1`` on Huang et al.'s output ``depth`` (see the module docstring).

    Args:
        edge_scale: the ``scale`` of :func:`sobel_edges` (per metre) that makes the target.
    """

    def __init__(self, edge_scale: float = 1.0) -> None:
        super().__init__()
        if not edge_scale > 0:
            raise ValueError(f"edge_scale must be > 0 (per metre of Sobel gradient), got {edge_scale}")
        self.edge_scale = float(edge_scale)
        self.unet = BoundaryUNet(1)

    def terms(self, outputs: dict[str, Tensor], gt: Tensor, mask: Tensor | None = None) -> dict[str, Tensor]:
        """``{"depth_L1", "bc_L1"}``, each a scalar averaged over all pixels."""
        if "depth" not in outputs:
            raise ValueError(f"huang_boundary_consistency trains on huang2019's output 'depth', got outputs "
                             f"{sorted(outputs)}; use it with huang2019")
        depth = outputs["depth"]
        if gt.shape != depth.shape:
            raise ValueError(f"gt must be the depth output's shape {tuple(depth.shape)} (N x 1 x H x W metres), "
                             f"got {tuple(gt.shape)}")
        valid = with_mask((gt > 0) & torch.isfinite(gt), mask)
        gt = torch.where(valid, gt.to(depth.dtype), 0.0)
        target = torch.where(valid, sobel_edges(gt, self.edge_scale), 0.0)
        return {"depth_L1": (torch.where(valid, depth, 0.0) - gt).abs().mean(),
                "bc_L1": (torch.where(valid, self.unet(depth), 0.0) - target).abs().mean()}

    def forward(self, outputs: dict[str, Tensor], gt: Tensor, mask: Tensor | None = None) -> Tensor:
        terms = self.terms(outputs, gt, mask)
        return terms["depth_L1"] + terms["bc_L1"]
