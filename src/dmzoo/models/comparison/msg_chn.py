"""MSG-CHN (Li et al., WACV 2020): the multi-scale guided cascade hourglass network, as a zoo model.

The published 32-channel version with encoder skips, ``network()`` of the official code
(anglixjtu/msg_chn_wacv20 @ 6910894, ``workspace/exp_msg_chn/network_exp_msg_chn.py``,
Apache-2.0), 363,971 parameters. This port is dmzoo's own code computing the same function,
with the official state-dict keys (a released checkpoint loads after dropping ``module.``).

The network (names as the paper's):

- **Image encoder**: five levels of 32 channels at 1, 1/2, 1/4, 1/8 and 1/16 of the input, from
  RGB in [0, 1]. It guides every hourglass: each takes three consecutive levels of it.
- **Cascade of three hourglasses** at 1/4, 1/2 and 1/1 resolution. Hourglass ``k``'s depth
  encoder (three levels of 32 channels) takes the sparse depth average-pooled to its resolution,
  ``avg_pool(d) / (avg_pool(mask) + 1e-4)`` metres with the mask ``depth > 0`` (the full-
  resolution one takes the depth itself), and, from the second on, the previous prediction
  upsampled x2; the previous hourglass's decoder features enter its encoder as skips, upsampled
  x2. Its decoder adds the image and depth features level by level, upsamples with transposed
  convolutions and predicts a **correction** (metres) that is added to the upsampled previous
  prediction. Every upsampling is bilinear with ``align_corners=True``.
- **Outputs** (metres, official names): ``output_d11`` the full-resolution prediction (used at
  test, :attr:`MSGCHN.main_output`), ``output_d12`` the second hourglass's prediction upsampled
  x2, ``output_d14`` the first one's upsampled x4. Sides must be multiples of 16 (the image
  encoder's 1/16 level); :class:`~dmzoo.models.comparison.base.ComparisonNet` pads and crops.

Official training (``params.json`` and the trainer): the loss ``msg_chn_mse``
(:class:`dmzoo.losses.msg_chn.MSGCHNLoss`), Adam at 1e-3 with weight decay 2e-4, the rate halved
every 5 epochs (``lr_schedule="step"``, ``lr_schedule_kwargs={"step_size": 5, "gamma": 0.5}``),
batch 16, 50 epochs (the released model is the one after epoch 28), on KITTI 1216 x 352 crops.
The official trainer steps its scheduler at the start of each 1-based epoch, so its first
halving comes after 4 epochs, then every 5.

Licences: the official network code is Apache-2.0; the released KITTI weights state no licence of
their own ("unstated (the repository's code is Apache-2.0)").
"""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from dmzoo.models.comparison.base import DEFAULT_MIN_DEPTH, ComparisonNet
from dmzoo.models.registry import register_model

__all__ = ["CHANNELS", "DepthDecoder", "DepthEncoder", "ImageEncoder", "MSGCHN", "msg_chn"]

#: Feature channels of every encoder and decoder level (the published 32-channel version).
CHANNELS = 32
#: Added to the pooled mask before dividing the pooled depth by it (the official constant).
POOL_EPS = 1e-4


def _conv(in_channels: int, out_channels: int, stride: int = 1) -> nn.Conv2d:
    """A 3 x 3 convolution keeping (stride 1) or halving (stride 2) the size."""
    return nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1)


def _stem(in_channels: int) -> nn.Sequential:
    """An encoder's first level, at the input's resolution: conv, ReLU, conv (keys ``.0``, ``.2``)."""
    return nn.Sequential(_conv(in_channels, CHANNELS), nn.ReLU(), _conv(CHANNELS, CHANNELS))


def _down() -> nn.Sequential:
    """An encoder level at half the previous one's size: ReLU, stride-2 conv, ReLU, conv."""
    return nn.Sequential(nn.ReLU(), _conv(CHANNELS, CHANNELS, 2), nn.ReLU(), _conv(CHANNELS, CHANNELS))


def _up() -> nn.Sequential:
    """A decoder level at twice the previous one's size: ReLU, stride-2 transposed conv, ReLU, conv."""
    return nn.Sequential(nn.ReLU(), nn.ConvTranspose2d(CHANNELS, CHANNELS, 3, stride=2, padding=1, output_padding=1),
                         nn.ReLU(), _conv(CHANNELS, CHANNELS))


def upsample(x: Tensor, factor: int) -> Tensor:
    """Bilinear upsampling by ``factor`` with ``align_corners=True``, as everywhere in MSG-CHN."""
    return F.interpolate(x, scale_factor=factor, mode="bilinear", align_corners=True)


def pooled_depth(depth: Tensor, valid: Tensor, factor: int) -> Tensor:
    """Sparse depth (metres) at ``1 / factor`` resolution: the mean of the valid readings of each cell
    (``avg_pool(d) / (avg_pool(mask) + 1e-4)``, so a cell without any is 0)."""
    return F.avg_pool2d(depth, factor, factor) / (F.avg_pool2d(valid, factor, factor) + POOL_EPS)


class ImageEncoder(nn.Module):
    """The image (guidance) encoder: RGB in [0, 1] to features at 1, 1/2, 1/4, 1/8, 1/16 (32 channels)."""

    def __init__(self) -> None:
        super().__init__()
        self.init = _stem(3)
        self.enc1, self.enc2, self.enc3, self.enc4 = _down(), _down(), _down(), _down()

    def forward(self, rgb: Tensor) -> tuple[Tensor, ...]:
        levels = [self.init(rgb)]
        for level in (self.enc1, self.enc2, self.enc3, self.enc4):
            levels.append(level(levels[-1]))
        return tuple(levels)


class DepthEncoder(nn.Module):
    """An hourglass's depth encoder: three levels (its resolution, 1/2, 1/4), 32 channels.

    Args:
        in_channels: 1 (the sparse depth, first hourglass) or 2 (sparse depth and the previous
            prediction upsampled, metres).
    """

    def __init__(self, in_channels: int) -> None:
        super().__init__()
        self.init = _stem(in_channels)
        self.enc1, self.enc2 = _down(), _down()

    def forward(self, x: Tensor, skips: tuple[Tensor, Tensor, Tensor] | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Features at three levels; ``skips``, the previous hourglass's decoder features at half
        this one's resolution (finest first), are upsampled x2 and added level by level."""
        x0 = self.init(x)
        if skips is not None:
            x0 = x0 + upsample(skips[0], 2)
        x1 = self.enc1(x0)
        if skips is not None:
            x1 = x1 + upsample(skips[1], 2)
        x2 = self.enc2(x1)
        if skips is not None:
            x2 = x2 + upsample(skips[2], 2)
        return x0, x1, x2


class DepthDecoder(nn.Module):
    """An hourglass's decoder: sums image and depth features per level, upsamples twice, predicts.

    Returns the features the next hourglass takes as skips (finest first) and the prediction
    head's output, a 1-channel correction in metres at the hourglass's resolution.
    """

    def __init__(self) -> None:
        super().__init__()
        self.dec2, self.dec1 = _up(), _up()
        self.prdct = nn.Sequential(nn.ReLU(), _conv(CHANNELS, CHANNELS), nn.ReLU(), _conv(CHANNELS, 1))

    def forward(self, depth_features: tuple[Tensor, ...], image_features: tuple[Tensor, ...]
                ) -> tuple[tuple[Tensor, Tensor, Tensor], Tensor]:
        fine, middle, coarse = (d + c for d, c in zip(depth_features, image_features))
        up_middle = self.dec2(coarse)
        up_fine = self.dec1(middle + up_middle)
        return (up_fine, up_middle, coarse), self.prdct(up_fine + fine)


class MSGCHN(ComparisonNet):
    """MSG-CHN (Li et al., WACV 2020), 32 channels with encoder skips: official outputs in metres.

    Args:
        min_depth, max_depth: metres; ``forward`` clamps ``output_d11`` to [min_depth, max_depth] before its log
            (max_depth None: no cap).
    """

    family = "MSG-CHN"
    paper = "Li et al. 2020 (WACV), A Multi-Scale Guided Cascade Hourglass Network for Depth Completion"
    code_licence = "Apache-2.0"
    weights_licence = "unstated (the repository's code is Apache-2.0)"
    multiple = 16
    main_output = "output_d11"
    summary = "multi-scale guided cascade of three hourglasses, image encoder skips (32 channels)"
    official_parameters = 363_971
    official_code = "anglixjtu/msg_chn_wacv20 @ 6910894 (workspace/exp_msg_chn)"
    official_loss = "msg_chn_mse"
    #: Every resize is by a fixed factor (2 x 2 and 4 x 4 pooling, x2 and x4 upsampling), which a
    #: trace records at any size: an example of any size traces.
    min_trace_side = 1

    def __init__(self, min_depth: float = DEFAULT_MIN_DEPTH, max_depth: float | None = None) -> None:
        super().__init__(min_depth, max_depth)
        self.rgb_encoder = ImageEncoder()
        self.depth_encoder1, self.depth_decoder1 = DepthEncoder(1), DepthDecoder()
        self.depth_encoder2, self.depth_decoder2 = DepthEncoder(2), DepthDecoder()
        self.depth_encoder3, self.depth_decoder3 = DepthEncoder(2), DepthDecoder()

    def official(self, rgb: Tensor, depth: Tensor, mask: Tensor, **extra: Tensor) -> dict[str, Tensor]:
        """The official ``forward(depth, rgb)``; its mask is ``depth > 0`` (``depth`` is 0 outside ``mask``)."""
        valid = (depth > 0).to(depth.dtype)
        image = self.rgb_encoder(rgb)
        # Hourglass 1, at 1/4: its prediction is the first estimate.
        skips, d14 = self.depth_decoder1(self.depth_encoder1(pooled_depth(depth, valid, 4)), image[2:5])
        # Hourglass 2, at 1/2: a correction of the first estimate upsampled.
        predict_d12 = upsample(d14, 2)
        features = self.depth_encoder2(torch.cat((pooled_depth(depth, valid, 2), predict_d12), 1), skips)
        skips, correction = self.depth_decoder2(features, image[1:4])
        # Hourglass 3, at full resolution.
        predict_d11 = upsample(correction + predict_d12, 2)
        features = self.depth_encoder3(torch.cat((depth, predict_d11), 1), skips)
        _, correction = self.depth_decoder3(features, image[0:3])
        return {"output_d11": correction + predict_d11, "output_d12": predict_d11,
                "output_d14": upsample(d14, 4)}


@register_model("msg_chn")
def msg_chn(pretrained: bool | str = False, **overrides) -> MSGCHN:
    """MSG-CHN, 32 channels with encoder skips (363,971 parameters); randomly initialised."""
    if pretrained:
        raise ValueError("msg_chn has no ImageNet or other start of its own; for the authors' KITTI weights "
                         "use the pretrained tag msg_chn.kitti (create_model('msg_chn.kitti', pretrained=True))")
    return MSGCHN(**overrides)
