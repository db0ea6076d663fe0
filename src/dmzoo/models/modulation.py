"""The decoder modulation branch: a mask encoder and SPADE blocks (Park et al. 2019)."""
from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from dmzoo.models.lrn import conv1x1, conv3x3, half_size, resize
from dmzoo.ops import in_export


def _at_least(value, minimum: int):
    """``max(value, minimum)`` for an int, a symbolic int (export) or a traced size tensor."""
    if isinstance(value, torch.Tensor):
        return value.clamp(min=minimum)
    return torch.sym_max(value, minimum)


class _SharedBilinearDownsample(torch.autograd.Function):
    """``F.interpolate(x, scale_factor=1 / s, mode="bilinear")`` for several even strides ``s`` at once.

    The forward is exactly those resizes. The backward is their exact adjoint: at scale
    ``1 / s`` (``s`` even) each output is the mean of the 2x2 pixels at its centre, so each
    gradient is spread back by four strided additions into one shared zero buffer. Separate
    resizes would each fill and then add a full-resolution gradient, which costs more than
    the resizes themselves in a training step.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, *strides: int) -> tuple[torch.Tensor, ...]:
        ctx.strides, ctx.shape, ctx.dtype = strides, x.shape, x.dtype
        ctx.set_materialize_grads(False)  # an unused resize passes None, and costs nothing
        ctx.channels_last = x.is_contiguous(memory_format=torch.channels_last) and not x.is_contiguous()
        return tuple(F.interpolate(x, scale_factor=1 / s, mode="bilinear", align_corners=False)
                     for s in strides)

    @staticmethod
    def backward(ctx, *grads: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        layout = torch.channels_last if ctx.channels_last else torch.contiguous_format
        accumulate = torch.promote_types(ctx.dtype, torch.float32)  # bf16 gradients add up in fp32
        device = next(g for g in grads if g is not None).device
        total = torch.zeros(ctx.shape, dtype=accumulate, device=device).contiguous(memory_format=layout)
        for s, grad in zip(ctx.strides, grads):
            if grad is None:
                continue
            quarter = grad.to(accumulate) * 0.25
            h, w = grad.shape[-2:]
            for row in (s // 2 - 1, s // 2):
                for col in (s // 2 - 1, s // 2):
                    total[..., row:row + s * h:s, col:col + s * w:s] += quarter
        return (total.to(ctx.dtype), *([None] * len(ctx.strides)))


def bilinear_downsamples(x: torch.Tensor, strides: Sequence[int]) -> list[torch.Tensor]:
    """``x`` resized bilinearly by ``1 / s`` for each even ``s`` in ``strides``, with one shared backward."""
    if any(s % 2 for s in strides):
        raise ValueError(f"bilinear_downsamples takes even strides, got {tuple(strides)}")
    if not strides:
        return []
    if not (torch.is_grad_enabled() and x.requires_grad):
        return [F.interpolate(x, scale_factor=1 / s, mode="bilinear", align_corners=False) for s in strides]
    return list(_SharedBilinearDownsample.apply(x, *strides))


class MaskEncoder(nn.Module):
    """Encode the validity mask at full resolution: conv3x3 1->32, LReLU, conv3x3 32->64, LReLU.

    Both convolutions have a bias, so that a mostly-zero mask still gives a signal. The authors'
    code feeds ``mask + 1`` (values 1 and 2); ``mask_offset`` keeps that choice adjustable.
    """

    def __init__(self, hidden: int = 32, out_channels: int = 64, negative_slope: float = 0.2,
                 mask_offset: float = 1.0, stride: int = 1) -> None:
        super().__init__()
        self.mask_offset = mask_offset
        self.out_channels = out_channels
        self.stride = stride
        self.net = nn.Sequential(conv3x3(1, hidden), nn.LeakyReLU(negative_slope),
                                 conv3x3(hidden, out_channels), nn.LeakyReLU(negative_slope))

    def forward(self, mask: torch.Tensor) -> torch.Tensor:
        """Features at ``1 / stride`` of the mask's resolution (stride 2: of the valid fraction
        of each 2x2 cell, ceil-sized)."""
        if self.stride > 1:
            mask = F.avg_pool2d(mask, self.stride, ceil_mode=True)
        return self.net(mask + self.mask_offset)


class SPADE(nn.Module):
    """Spatially-adaptive denormalisation: ``(1 + gamma(m)) * BN(x) + beta(m)``.

    The normalisation is a BatchNorm without affine parameters (the paper's batch mean and biased
    standard deviation per channel); ``gamma`` and ``beta`` are 3x3 convolutions of the mask
    features without bias, resized bilinearly to the input's size.
    """

    def __init__(self, channels: int, mask_channels: int, kernel_size: int = 3) -> None:
        super().__init__()
        self.norm = nn.BatchNorm2d(channels, affine=False)
        self.gamma = nn.Conv2d(mask_channels, channels, kernel_size, padding=kernel_size // 2,
                               bias=False)
        self.beta = nn.Conv2d(mask_channels, channels, kernel_size, padding=kernel_size // 2,
                              bias=False)

    def forward(self, x: torch.Tensor, mask_features: torch.Tensor) -> torch.Tensor:
        m = resize(mask_features, x.shape[-2:])
        return self.modulate(x, self.gamma(m), self.beta(m))

    def modulate(self, x: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
        """``(1 + gamma) * BN(x) + beta``, for ``gamma`` and ``beta`` already computed."""
        return torch.addcmul(beta, 1 + gamma, self.norm(x))


class SPADEBlock(nn.Module):
    """``SPADE -> act -> conv3x3 -> SPADE -> act -> conv3x3`` plus a residual.

    The hidden width is ``min(in, out)``; the residual is a 1x1 convolution without bias where
    the channel count changes, the identity otherwise.
    """

    def __init__(self, in_channels: int, out_channels: int, mask_channels: int,
                 negative_slope: float = 0.2, separable: bool = False) -> None:
        super().__init__()
        hidden = min(in_channels, out_channels)
        kernel = 1 if separable else 3
        self.spade1 = SPADE(in_channels, mask_channels, kernel)
        self.conv1 = conv3x3(in_channels, hidden)
        self.spade2 = SPADE(hidden, mask_channels, kernel)
        self.conv2 = conv3x3(hidden, out_channels)
        self.act = nn.LeakyReLU(negative_slope)
        self.shortcut = (nn.Identity() if in_channels == out_channels
                         else conv1x1(in_channels, out_channels))
        # Depthwise-separable modulation (the lite models): one depthwise 3x3 convolution of the
        # mask features, shared by both SPADE layers, whose gamma and beta are then 1x1.
        self.mask_depthwise = (nn.Conv2d(mask_channels, mask_channels, 3, padding=1,
                                         groups=mask_channels, bias=False) if separable else None)

    def forward(self, x: torch.Tensor, mask_features: torch.Tensor) -> torch.Tensor:
        # Both SPADE layers see the same mask features at the same size: resize them once and
        # compute the four gamma and beta maps with one convolution over the stacked kernels
        # (the same function as four separate convolutions).
        m = resize(mask_features, x.shape[-2:])
        if self.mask_depthwise is not None:
            m = self.mask_depthwise(m)
        kernels = [self.spade1.gamma.weight, self.spade1.beta.weight,
                   self.spade2.gamma.weight, self.spade2.beta.weight]
        maps = F.conv2d(m, torch.cat(kernels), padding=kernels[0].shape[-1] // 2)
        gamma1, beta1, gamma2, beta2 = maps.split([k.shape[0] for k in kernels], dim=1)
        h = self.conv1(self.act(self.spade1.modulate(x, gamma1, beta1)))
        h = self.conv2(self.act(self.spade2.modulate(h, gamma2, beta2)))
        return self.shortcut(x) + h


class MaskProjection(nn.Module):
    """Bring the shared 64-channel mask features to one decoder scale: resize, conv3x3, LReLU.

    Args:
        stride: the decoder scale's stride (32, 16, 8, 4, 2 or 1).
        mode: ``"scale_factor"`` (the authors'): resize by ``1 / stride``, then a 3x3 convolution
            without padding (the SPADE layers resize the result to their input's size). Inputs
            under ``3 * stride`` pixels, where the authors' model fails, are replicate-padded;
            ``"size"``: resize to the decoder map's size, then a padded 3x3 convolution.
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int,
                 mode: str = "scale_factor", negative_slope: float = 0.2) -> None:
        super().__init__()
        if mode not in ("scale_factor", "size"):
            raise ValueError(f"mask projection mode must be 'scale_factor' or 'size', got {mode!r}")
        self.stride, self.mode = stride, mode
        self.conv = conv3x3(in_channels, out_channels, padding=0 if mode == "scale_factor" else 1)
        self.act = nn.LeakyReLU(negative_slope)

    def takes_authors_path(self, mask_features: torch.Tensor) -> bool:
        """Whether :meth:`forward` resizes ``mask_features`` exactly as the authors' model does."""
        height, width = mask_features.shape[-2:]
        return (self.mode == "scale_factor" and not in_export()
                and height >= 3 * self.stride and width >= 3 * self.stride)

    def forward(self, mask_features: torch.Tensor, ref: torch.Tensor,
                resized: torch.Tensor | None = None) -> torch.Tensor:
        """Project ``mask_features`` to the scale of ``ref``; ``resized``, when given, is
        ``mask_features`` already resized by ``1 / stride`` (the authors' path)."""
        if resized is not None:
            return self.act(self.conv(resized))
        if self.mode == "size":
            return self.act(self.conv(resize(mask_features, ref.shape[-2:])))
        s, (height, width) = self.stride, mask_features.shape[-2:]
        if self.takes_authors_path(mask_features):
            m = mask_features
            if s > 1:
                m = F.interpolate(m, scale_factor=1 / s, mode="bilinear", align_corners=False)
            return self.act(self.conv(m))
        # Under 3 * stride pixels the unpadded convolution would see fewer than 3 pixels, and
        # the authors' model fails. Replicate-padding by 3 * stride, then keeping the first
        # max(n // stride - 2, 1) outputs, gives the authors' values wherever they exist (the
        # padding only reaches outputs past those) and one output below. Exported graphs always
        # take this path, so that one graph serves every size.
        m = F.pad(mask_features, (0, 3 * s, 0, 3 * s), mode="replicate")
        if s > 1:
            m = F.interpolate(m, scale_factor=1 / s, mode="bilinear", align_corners=False)
        out = self.act(self.conv(m))
        return out[..., :_at_least(height // s - 2, 1), :_at_least(width // s - 2, 1)]


class DecoderModulation(nn.Module):
    """The whole modulation branch: the shared mask encoder and six SPADE blocks.

    Four blocks follow the four CRPs (channels ``decoder_channels``, strides 32, 16, 8, 4); two
    more, each after a x2 upsampling, bring the map back to full resolution (32 -> 16, 16 -> 16).
    Each block gets the mask features brought to its scale and projected to ``mask_channels[i]``
    (256, 128, 64, 32, 32, 16) by a :class:`MaskProjection`.

    Args:
        projection: the projections' ``mode`` (see :class:`MaskProjection`).
        upsample_align_corners: ``align_corners`` of the two x2 bilinear upsamplings.
        mask_encoder_stride: run the mask encoder at ``1 / stride`` resolution (the lite
            models: 2, a quarter of the full-resolution cost; needs ``projection="size"``).
        separable: depthwise-separable SPADE modulation (see :class:`SPADEBlock`).
    """

    STRIDES = (32, 16, 8, 4, 2, 1)

    def __init__(self, decoder_channels: Sequence[int] = (256, 128, 64, 32),
                 mask_channels: Sequence[int] = (256, 128, 64, 32, 32, 16),
                 head_channels: Sequence[int] = (16, 16), mask_features: int = 64,
                 negative_slope: float = 0.2, mask_offset: float = 1.0,
                 projection: str = "scale_factor", upsample_align_corners: bool = False,
                 mask_encoder_stride: int = 1, separable: bool = False) -> None:
        super().__init__()
        if len(mask_channels) != len(decoder_channels) + len(head_channels):
            raise ValueError("mask_channels needs one entry per SPADE block "
                             f"({len(decoder_channels) + len(head_channels)}), got {tuple(mask_channels)}")
        ins = list(decoder_channels) + [decoder_channels[-1], head_channels[0]]
        outs = list(decoder_channels) + list(head_channels)
        if mask_encoder_stride > 1 and projection != "size":
            raise ValueError("a mask encoder at reduced resolution needs projection='size'")
        self.mask_encoder = MaskEncoder(out_channels=mask_features, negative_slope=negative_slope,
                                        mask_offset=mask_offset, stride=mask_encoder_stride)
        self.projections = nn.ModuleList(
            MaskProjection(mask_features, c, s, projection, negative_slope)
            for c, s in zip(mask_channels, self.STRIDES))
        self.blocks = nn.ModuleList(SPADEBlock(i, o, m, negative_slope, separable)
                                    for i, o, m in zip(ins, outs, mask_channels))
        self.num_decoder_blocks = len(decoder_channels)
        self.upsample_align_corners = upsample_align_corners

    def resized_mask_features(self, mask_features: torch.Tensor) -> list[torch.Tensor | None]:
        """Per block, the mask features resized by ``1 / stride`` where its projection takes the
        authors' path (``None`` elsewhere), all resized together (:func:`bilinear_downsamples`)."""
        chosen = [i for i, p in enumerate(self.projections)
                  if p.stride > 1 and p.takes_authors_path(mask_features)]
        resized = bilinear_downsamples(mask_features, [self.projections[i].stride for i in chosen])
        by_block = dict(zip(chosen, resized))
        return [by_block.get(i) for i in range(len(self.projections))]

    def block(self, index: int, x: torch.Tensor, mask_features: torch.Tensor,
              resized: torch.Tensor | None = None) -> torch.Tensor:
        """Apply SPADE block ``index`` to ``x``, modulated by the shared mask features
        (``resized``: those of :meth:`resized_mask_features` for this block)."""
        return self.blocks[index](x, self.projections[index](mask_features, x, resized))

    def upsample(self, x: torch.Tensor, mask_features: torch.Tensor, size: tuple[int, int],
                 resized: Sequence[torch.Tensor | None] = (None, None)) -> torch.Tensor:
        """The last two blocks: stride 4 -> up to ceil(H/2) -> block -> up to ``size`` -> block.

        Going to explicit sizes keeps the output at the input's H x W for any size.
        """
        first, corners = self.num_decoder_blocks, self.upsample_align_corners
        x = self.block(first, resize(x, half_size(size), corners), mask_features, resized[0])
        return self.block(first + 1, resize(x, size, corners), mask_features, resized[1])
