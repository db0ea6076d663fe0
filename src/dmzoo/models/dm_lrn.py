"""DM-LRN and its ablations LRN and LRN + mask, with their registered builders."""
from __future__ import annotations

from functools import partial
from pathlib import Path

import torch
from torch import nn

from dmzoo.models.base import DepthCompletionModel
from dmzoo.models.encoder import EfficientNetEncoder
from dmzoo.models.lrn import LRNDecoder, LRNHead, conv3x3
from dmzoo.models.modulation import DecoderModulation
from dmzoo.models.registry import register_model

#: The three variants of the paper: (extra mask input channel, decoder modulation).
VARIANTS = {"lrn": (False, False), "lrn_mask": (True, False), "dm_lrn": (False, True)}


class DepthHead(nn.Module):
    """DM-LRN's output head: depthwise 1x1 convolution, then conv3x3 to one channel (log depth)."""

    def __init__(self, channels: int = 16) -> None:
        super().__init__()
        self.depthwise = nn.Conv2d(channels, channels, 1, groups=channels)
        self.out = conv3x3(channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.depthwise(x))


class DMLRN(DepthCompletionModel):
    """EfficientNet encoder + Light-Weight RefineNet decoder, optionally modulated by the mask.

    Args:
        variant: ``"dm_lrn"`` (RGB + depth in, decoder modulated by the mask), ``"lrn"`` (RGB +
            depth in, plain decoder) or ``"lrn_mask"`` (RGB + depth + mask in, plain decoder).
        encoder: timm EfficientNet name (``efficientnet_b0`` .. ``efficientnet_b4``).
        pretrained: ``False``, ``True`` (ImageNet from the timm hub) or a local state-dict path.
        decoder_width: LRN channels at stride 32 (256).
        negative_slope: slope of every decoder LeakyReLU (0.2).
        mask_offset: added to the mask before the mask encoder (1.0, as the authors' code).
        **normalization: ``rgb_mean``, ``rgb_std``, ``depth_mean``, ``depth_std`` (see base).
    """

    def __init__(self, variant: str = "dm_lrn", encoder: str = "efficientnet_b0",
                 pretrained: bool | str | Path = False, decoder_width: int = 256,
                 negative_slope: float = 0.2, mask_offset: float = 1.0, **normalization) -> None:
        super().__init__(**normalization)
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; choose one of {sorted(VARIANTS)}")
        self.variant = variant
        self.mask_input, self.modulated = VARIANTS[variant]
        self.encoder = EfficientNetEncoder(encoder, in_chans=5 if self.mask_input else 4,
                                           pretrained=pretrained)
        self.decoder = LRNDecoder(self.encoder.channels, decoder_width, negative_slope)
        last = self.decoder.channels[-1]
        if self.modulated:
            self.modulation = DecoderModulation(self.decoder.channels,
                                                mask_channels=(*self.decoder.channels, last, last // 2),
                                                head_channels=(last // 2, last // 2),
                                                negative_slope=negative_slope,
                                                mask_offset=mask_offset)
            self.head = DepthHead(last // 2)
        else:
            self.head = LRNHead(last, negative_slope)

    def forward_normalized(self, rgb: torch.Tensor, depth: torch.Tensor,
                           mask: torch.Tensor) -> torch.Tensor:
        inputs = [rgb, depth, mask] if self.mask_input else [rgb, depth]
        features = self.encoder(torch.cat(inputs, dim=1))
        size = (rgb.shape[-2], rgb.shape[-1])
        if not self.modulated:
            return self.head(self.decoder(features), size)
        mask_features = self.modulation.mask_encoder(mask)
        refine = [partial(self.modulation.block, i, mask_features=mask_features)
                  for i in range(self.modulation.num_decoder_blocks)]
        x = self.decoder(features, refine)
        return self.head(self.modulation.upsample(x, mask_features, size))


def _builder(variant: str, backbone: int):
    def build(pretrained: bool | str | Path = False, **overrides) -> DMLRN:
        overrides.setdefault("encoder", f"efficientnet_b{backbone}")
        return DMLRN(variant=variant, pretrained=pretrained, **overrides)

    build.__name__ = f"{variant}_b{backbone}"
    build.__doc__ = (f"{variant.upper().replace('_', '-')} with an EfficientNet-B{backbone} encoder "
                     f"({DMLRN.__doc__.splitlines()[0]})")
    return build


for _variant in VARIANTS:
    for _b in range(5):
        register_model(f"{_variant}_b{_b}")(_builder(_variant, _b))
