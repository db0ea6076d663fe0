"""The EfficientNet encoder of DM-LRN, tapped at strides 4, 8, 16 and 32."""
from __future__ import annotations

from pathlib import Path

import timm
import torch
from torch import nn

#: Channels of the four taps (strides 4, 8, 16, 32) of each backbone, from DESIGN.md section 1.
ENCODER_CHANNELS: dict[str, tuple[int, int, int, int]] = {
    "efficientnet_b0": (24, 40, 112, 320),
    "efficientnet_b1": (24, 40, 112, 320),
    "efficientnet_b2": (24, 48, 120, 352),
    "efficientnet_b3": (32, 48, 136, 384),
    "efficientnet_b4": (32, 56, 160, 448),
}
ENCODER_STRIDES = (4, 8, 16, 32)


class EfficientNetEncoder(nn.Module):
    """A timm EfficientNet returning its stride 4, 8, 16 and 32 feature maps.

    The extra input channels (depth, and the mask for ``lrn_mask``) are handled by timm's
    ``in_chans``, which, when ImageNet weights are loaded, adapts the pretrained RGB stem by
    repeating and rescaling its filters. This is the cleaner equivalent of the authors' extra
    7x7 stem convolution.

    Args:
        name: a timm EfficientNet name, e.g. ``efficientnet_b0`` or the TF-ported
            ``tf_efficientnet_b4`` (the authors' "same"-padding variant).
        in_chans: input channels (4 for RGB + depth, 5 with the mask).
        pretrained: ``False`` (random init), ``True`` (ImageNet weights from the timm hub) or a
            path to a local timm state dict (``.pth``/``.bin``/``.safetensors``).
    """

    def __init__(self, name: str = "efficientnet_b0", in_chans: int = 4,
                 pretrained: bool | str | Path = False) -> None:
        super().__init__()
        kwargs = dict(features_only=True, in_chans=in_chans, out_indices=(1, 2, 3, 4))
        if isinstance(pretrained, (str, Path)):
            path = Path(pretrained)
            if not path.is_file():
                raise FileNotFoundError(
                    f"pretrained weights file {str(path)!r} does not exist; pass the path of a timm "
                    f"state dict for {name!r} (for example one saved with "
                    f"torch.save(timm.create_model({name!r}, pretrained=True).state_dict(), path))")
            kwargs.update(pretrained=True, pretrained_cfg_overlay=dict(file=str(path)))
        else:
            kwargs.update(pretrained=bool(pretrained))
        try:
            self.body = timm.create_model(name, **kwargs)
        except (OSError, RuntimeError, ConnectionError) as err:
            if pretrained is True:
                raise RuntimeError(
                    f"could not download ImageNet weights for {name!r} ({type(err).__name__}: {err}). "
                    "Without network access, pass a local timm state dict instead: "
                    "create_model(..., pretrained='path/to/weights.pth'), or pretrained=False "
                    "for random initialisation.") from err
            raise
        self.channels: tuple[int, ...] = tuple(self.body.feature_info.channels())
        self.strides: tuple[int, ...] = tuple(self.body.feature_info.reduction())
        self.in_chans = in_chans

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Return the feature maps at strides 4, 8, 16, 32 (sizes ceil(H / stride))."""
        return self.body(x)
