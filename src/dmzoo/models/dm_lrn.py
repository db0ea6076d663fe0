"""DM-LRN and its ablations LRN and LRN + mask, with their registered builders."""
from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dmzoo.models.base import DepthCompletionNet
from dmzoo.models.encoder import EfficientNetEncoder
from dmzoo.models.lrn import LRNDecoder, LRNHead, conv3x3
from dmzoo.models.modulation import DecoderModulation
from dmzoo.models.registry import register_model

#: The three variants of the paper, and a cheaper modulation of dmzoo's own:
#: (extra mask input channel, decoder modulation).
VARIANTS = {"lrn": (False, False), "lrn_mask": (True, False), "dm_lrn": (False, True),
            "dm_lrn_lite": (False, True)}
#: ``dm_lrn_lite``: not in the paper. The mask encoder runs at half resolution, and the SPADE
#: modulation is depthwise-separable; see ``benchmarks/modulation_cost.py`` for its cost.
LITE_MODULATION = dict(mask_encoder_stride=2, separable=True, projection="size")

#: Named sets of the construction options. ``authors`` computes the function of the authors'
#: released code and loads their checkpoints; ``timm`` is timm's native EfficientNet build
#: with the decoder choices of dmzoo 0.1. Any option passed explicitly overrides the preset.
BUILDS: dict[str, dict[str, Any]] = {
    "authors": dict(encoder_family="tf_efficientnet", stem="conv7x7", taps="authors",
                    drop_path_rate=0.2, bn_momentum=0.01, fuse_activation="relu",
                    fuse_align_corners=True, mask_projection="scale_factor"),
    "timm": dict(encoder_family="efficientnet", stem="in_chans", taps="stages",
                 drop_path_rate=0.0, bn_momentum=None, fuse_activation="leaky_relu",
                 fuse_align_corners=False, mask_projection="size"),
}


class DepthHead(nn.Module):
    """DM-LRN's output head: depthwise 1x1 convolution, then conv3x3 to one channel (log depth)."""

    def __init__(self, channels: int = 16) -> None:
        super().__init__()
        self.depthwise = nn.Conv2d(channels, channels, 1, groups=channels)
        self.out = conv3x3(channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.depthwise(x))


class DMLRN(DepthCompletionNet):
    """EfficientNet encoder + Light-Weight RefineNet decoder, optionally modulated by the mask.

    Args:
        variant: ``"dm_lrn"`` (RGB + depth in, decoder modulated by the mask), ``"lrn"`` (RGB +
            depth in, plain decoder), ``"lrn_mask"`` (RGB + depth + mask in, plain decoder) or
            ``"dm_lrn_lite"`` (DM-LRN with the cheaper :data:`LITE_MODULATION`, not the paper's).
        backbone: EfficientNet size, 0..4.
        build: ``"authors"`` (default) or ``"timm"``, the preset of the options below.
        pretrained: encoder weights: ``False``, ``True`` (ImageNet: the authors' start for the
            ``tf_efficientnet`` family, timm's for ``efficientnet``), ``"timm"`` /
            ``"timm:<name>.<tag>"`` (timm's hub weights) or a local file (see
            :class:`EfficientNetEncoder`).
        decoder_width: LRN channels at stride 32 (256).
        negative_slope: slope of the decoder's LeakyReLUs (0.2).
        mask_offset: added to the mask before the mask encoder (1.0, as the authors' code).
        encoder_family: ``"tf_efficientnet"`` (TF "same" padding, BN eps 1e-3) or
            ``"efficientnet"`` (symmetric padding, BN eps 1e-5).
        stem, taps, drop_path_rate, bn_momentum: see :class:`EfficientNetEncoder`.
        fuse_activation, fuse_align_corners: see :class:`LRNDecoder`.
        mask_projection: see :class:`MaskProjection`.
        **normalization: ``rgb_mean``, ``rgb_std``, ``depth_mean``, ``depth_std`` (see base).
    """

    #: The code is dmzoo's own (its licence); the model table shows it.
    code_licence = "MIT"
    #: The authors' released weights (saic-vul/saic_depth_completion, MPL-2.0): :data:`PRETRAINED`'s licence.
    weights_licence = "MPL-2.0"

    def __init__(self, variant: str = "dm_lrn", backbone: int = 0, build: str = "authors",
                 pretrained: bool | str | Path = False, decoder_width: int = 256,
                 negative_slope: float = 0.2, mask_offset: float = 1.0,
                 encoder_family: str | None = None, stem: str | None = None,
                 taps: str | tuple[int, ...] | None = None, drop_path_rate: float | None = None,
                 bn_momentum: float | None | str = "preset", fuse_activation: str | None = None,
                 fuse_align_corners: bool | None = None, mask_projection: str | None = None,
                 **normalization) -> None:
        super().__init__(**normalization)
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; choose one of {sorted(VARIANTS)}")
        if build not in BUILDS:
            raise ValueError(f"unknown build {build!r}; choose one of {sorted(BUILDS)}")
        given = dict(encoder_family=encoder_family, stem=stem, taps=taps,
                     drop_path_rate=drop_path_rate, fuse_activation=fuse_activation,
                     fuse_align_corners=fuse_align_corners, mask_projection=mask_projection)
        options = dict(BUILDS[build], **{k: v for k, v in given.items() if v is not None})
        if bn_momentum != "preset":
            options["bn_momentum"] = bn_momentum
        self.variant, self.build, self.options = variant, build, options
        self.mask_input, self.modulated = VARIANTS[variant]
        self.encoder = EfficientNetEncoder(
            f"{options['encoder_family']}_b{backbone}", in_chans=5 if self.mask_input else 4,
            pretrained=pretrained, stem=options["stem"], taps=options["taps"],
            drop_path_rate=options["drop_path_rate"], bn_momentum=options["bn_momentum"])
        self.decoder = LRNDecoder(self.encoder.channels, decoder_width,
                                  options["fuse_activation"], options["fuse_align_corners"],
                                  negative_slope)
        last = self.decoder.channels[-1]
        if self.modulated:
            modulation = dict(projection=options["mask_projection"])
            if variant == "dm_lrn_lite":
                modulation = LITE_MODULATION
            self.modulation = DecoderModulation(
                self.decoder.channels, mask_channels=(*self.decoder.channels, last, last // 2),
                head_channels=(last // 2, last // 2), negative_slope=negative_slope,
                mask_offset=mask_offset, **modulation)
            self.head = DepthHead(last // 2)
        else:
            self.head = LRNHead(last, negative_slope)

    @property
    def min_trace_side(self) -> int:
        """33 with the authors' mask projections, else 17 (see the base class).

        Up to 16 x 16 the stride-16 and stride-32 maps are both 1 x 1, so FUSE resizes between
        equal sizes; up to 32 x 32 so are the stride-32 map and the crop of its mask projection
        (``max(n // 32 - 2, 1)`` pixels), which the SPADE layers resize to it.
        """
        if self.modulated and any(p.mode == "scale_factor" for p in self.modulation.projections):
            return 33
        return 17

    def forward_normalized(self, rgb: torch.Tensor, depth: torch.Tensor,
                           mask: torch.Tensor) -> torch.Tensor:
        inputs = [rgb, depth, mask] if self.mask_input else [rgb, depth]
        features = self.encoder(torch.cat(inputs, dim=1))
        size = (rgb.shape[-2], rgb.shape[-1])
        if not self.modulated:
            return self.head(self.decoder(features), size)
        mask_features = self.modulation.mask_encoder(mask)
        resized = self.modulation.resized_mask_features(mask_features)
        decoder_blocks = self.modulation.num_decoder_blocks
        refine = [partial(self.modulation.block, i, mask_features=mask_features, resized=resized[i])
                  for i in range(decoder_blocks)]
        x = self.decoder(features, refine)
        return self.head(self.modulation.upsample(x, mask_features, size, resized[decoder_blocks:]))


def _builder(variant: str, backbone: int):
    def build(pretrained: bool | str | Path = False, **overrides) -> DMLRN:
        return DMLRN(variant=variant, backbone=backbone, pretrained=pretrained, **overrides)

    build.__name__ = f"{variant}_b{backbone}"
    build.__doc__ = (f"{variant.upper().replace('_', '-')} with an EfficientNet-B{backbone} encoder "
                     f"({DMLRN.__doc__.splitlines()[0]})")
    return build


for _variant in VARIANTS:
    for _b in range(5):
        register_model(f"{_variant}_b{_b}")(_builder(_variant, _b))
