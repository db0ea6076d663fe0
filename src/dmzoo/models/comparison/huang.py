"""Huang et al. 2019: gated convolutions over RGB, depth, normals and occlusion boundaries.

Y.-K. Huang, T.-H. Wu, Y.-C. Liu and W. H. Hsu, "Indoor Depth Completion with Boundary
Consistency and Self-Attention", ICCV Workshops (RLQ) 2019. dmzoo's port computes the function
of the official ``GatedConvSkipConnectionModel(in_channel=9)`` (github.com/patrickwu2/
Depth-Completion, MIT licence; the released weights carry no licence of their own, so the
repository's applies). The port is dmzoo's own code; its state dict has the official keys, so
release checkpoints load strictly.

The network's input is 9 channels at 256x320 in the paper: RGB in [0, 1], depth in metres, the
surface normals and occlusion boundary that Zhang & Funkhouser's networks estimate from the
colour image, stored as 8-bit PNGs in the release and normalised by the official loader as
``(png - 90) / 180`` (normals, 3 channels) and ``(png[..., 2] - 127.5) / 255`` (boundary, the
PNG's third channel), and the mask ``depth > 0``. :func:`normals_from_png` and
:func:`boundary_from_png` turn the PNG arrays into that form; ``MatterportDataModule(guidance=True)``
reads them into the batch.

Every layer is a gated convolution (the paper's "self-attention"):
``sigmoid(conv_gating(x)) * leaky_relu(conv_feature(x), 0.2)``. The official layers wrap each
convolution in spectral normalisation, but the wrapped convolution computes with its own
``weight`` (the same tensor as the wrapper's ``weight_orig``), so the normalisation never reaches
the output: dmzoo keeps its keys (``weight_orig``, ``bias``, ``weight_u``, ``weight_v``) in the
state dict, tied to the convolution's tensors or as unused buffers, and computes what the
official forward computes.
"""
from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Literal

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from dmzoo.models.comparison.base import DEFAULT_MIN_DEPTH, ComparisonNet
from dmzoo.models.registry import register_model

__all__ = ["GatedConv", "GatedUpConv", "HuangNet", "MISSING_GUIDANCE", "SpectralNormConv", "boundary_from_png",
           "huang2019", "normals_from_png", "official_alias"]

#: ``HuangNet(missing_guidance=...)``: what the network receives when no normals or boundary are given.
MISSING_GUIDANCE = ("zeros", "error")
#: The official loader's normalisation of the PNGs: ``(png - offset) / scale``.
NORMALS_OFFSET, NORMALS_SCALE = 90.0, 180.0
BOUNDARY_OFFSET, BOUNDARY_SCALE = 127.5, 255.0
#: Channel widths of the seven stages (the official ``c_num`` is 48).
WIDTH = 48


def _png_channels(png: np.ndarray, name: str) -> np.ndarray:
    """An (H, W, C) uint8 PNG array as float32; a 16-bit array keeps its high byte, as Pillow
    (the official loader's reader) decodes a 16-bit colour PNG."""
    png = np.asarray(png)
    if png.ndim != 3 or png.shape[-1] < 3:
        raise ValueError(f"{name} must be an H x W x 3 PNG array (as numpy.asarray(PIL.Image.open(path)) gives), "
                         f"got shape {png.shape}")
    if png.dtype == np.uint16:
        png = png >> 8
    elif png.dtype != np.uint8:
        raise ValueError(f"{name} must be the PNG's uint8 (or uint16) values, got {png.dtype}; "
                         "read it with numpy.asarray(PIL.Image.open(path))")
    return png.astype(np.float32)


def normals_from_png(png: np.ndarray) -> Tensor:
    """The release's ``estimate_normal`` PNG (H x W x 3) as the network takes it: 3 x H x W,
    ``(png - 90) / 180``."""
    values = _png_channels(png, "the normals PNG")[..., :3]
    return torch.from_numpy((values - NORMALS_OFFSET) / NORMALS_SCALE).permute(2, 0, 1).contiguous()


def boundary_from_png(png: np.ndarray) -> Tensor:
    """The release's ``estimate_boundary`` PNG (H x W x 3) as the network takes it: its third
    channel, 1 x H x W, ``(png[..., 2] - 127.5) / 255``."""
    values = _png_channels(png, "the boundary PNG")[..., 2]
    return torch.from_numpy((values - BOUNDARY_OFFSET) / BOUNDARY_SCALE)[None].contiguous()


def official_alias(key: str) -> str:
    """The state-dict key whose tensor ``key`` shares in the official model (itself if none).

    ``generator.<i>.*`` is ``gconv_layer_<i+1>.*``; a wrapper's ``weight_orig`` and ``bias`` are
    its convolution's ``layer.weight`` and ``layer.bias``.
    """
    if key.startswith("generator."):
        _, stage, rest = key.split(".", 2)
        key = f"gconv_layer_{int(stage) + 1}.{rest}"
    head, _, leaf = key.rpartition(".")
    if head.endswith("Conv") and leaf in ("weight_orig", "bias"):
        return f"{head}.layer.{'weight' if leaf == 'weight_orig' else 'bias'}"
    return key


class SpectralNormConv(nn.Module):
    """One convolution of a gated layer with the official spectral-norm wrapper's state.

    ``layer`` is the convolution the forward uses. ``weight_orig`` and ``bias`` are the same
    parameters as ``layer.weight`` and ``layer.bias`` (tied, as in the official model), and the
    buffers ``weight_u`` (out channels) and ``weight_v`` (in x k x k) are the power-iteration
    vectors of the official wrapper, which never reach the output; they are kept so that
    release checkpoints load strictly, and are not updated.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int,
                 dilation: int) -> None:
        super().__init__()
        conv = nn.Conv2d(in_channels, out_channels, kernel_size, stride,
                         padding=(kernel_size - 1) * dilation // 2, dilation=dilation)
        self.bias = conv.bias
        self.weight_orig = conv.weight
        self.register_buffer("weight_u", torch.zeros(out_channels))
        self.register_buffer("weight_v", torch.zeros(in_channels * kernel_size * kernel_size))
        self.layer = conv

    def forward(self, x: Tensor) -> Tensor:
        return self.layer(x)


class GatedConv(nn.Module):
    """A gated convolution: ``sigmoid(gating) * leaky_relu(feature, 0.2)``, padding keeping the
    size (divided by ``stride``)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1,
                 dilation: int = 1) -> None:
        super().__init__()
        self.gatingConv = SpectralNormConv(in_channels, out_channels, kernel_size, stride, dilation)
        self.featureConv = SpectralNormConv(in_channels, out_channels, kernel_size, stride, dilation)

    def forward(self, x: Tensor) -> Tensor:
        return torch.sigmoid(self.gatingConv(x)) * F.leaky_relu(self.featureConv(x), 0.2)


class GatedUpConv(nn.Module):
    """Nearest-neighbour x2 upsampling, then a gated convolution."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int) -> None:
        super().__init__()
        self.conv = GatedConv(in_channels, out_channels, kernel_size)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(F.interpolate(x, scale_factor=2.0, mode="nearest"))


class HuangNet(ComparisonNet):
    """Huang et al.'s gated-convolution encoder-decoder with skip additions (6,558,434 parameters).

    Stages (``gconv_layer_1`` .. ``_7``), output sizes for an H x W input: 1, encoder, H/2 (96
    channels); 2, H/4 (192); 3, two convolutions at H/4; 4, dilations 2, 4, 8, 16 at H/4, plus
    stage 2's output; 5, two convolutions and an upsampling one to H/2 (96), plus stage 1's
    output; 6, upsampling to H (48); 7, three convolutions to 1 channel: depth in metres, not
    clamped (the last LeakyReLU lets it go below 0). H and W must be multiples of 4 (the input
    is padded to them).

    Args:
        missing_guidance: what the network receives when ``normals`` or ``boundary`` is not
            given: ``"zeros"`` (the normalised value 0, i.e. PNG values 90 and 127.5: an
            adaptation of the paper's input, warned once) or ``"error"`` (refuse).
        min_depth, max_depth: metres; the output is clamped to [min_depth, max_depth] before its
            log (``forward``; max_depth None: no cap).
    """

    family = "Huang et al. 2019"
    paper = ("Huang, Wu, Liu and Hsu, Indoor Depth Completion with Boundary Consistency and "
             "Self-Attention, ICCV Workshops (RLQ) 2019")
    code_licence = "MIT"
    weights_licence = "unstated (the repository's code is MIT)"
    multiple = 4
    main_output = "depth"
    summary = "gated convolutions with skip additions; RGB, depth, estimated normals and boundaries, mask in"
    official_parameters = 6_558_434
    official_code = "patrickwu2/Depth-Completion @ 5461d45"
    official_loss = "huang_boundary_consistency"
    extra_inputs = ("normals", "boundary")
    #: Channels of each keyword input.
    extra_channels = {"normals": 3, "boundary": 1}

    def __init__(self, missing_guidance: Literal["zeros", "error"] = "zeros",
                 min_depth: float = DEFAULT_MIN_DEPTH, max_depth: float | None = None) -> None:
        super().__init__(min_depth=min_depth, max_depth=max_depth)
        if missing_guidance not in MISSING_GUIDANCE:
            raise ValueError(f"missing_guidance must be one of {MISSING_GUIDANCE}, got {missing_guidance!r}")
        self.missing_guidance = missing_guidance
        self._warned_missing = False
        c = WIDTH
        self.gconv_layer_1 = nn.Sequential(GatedConv(9, c, 5), GatedConv(c, 2 * c, 3, stride=2))
        self.gconv_layer_2 = nn.Sequential(GatedConv(2 * c, 2 * c, 3), GatedConv(2 * c, 4 * c, 3, stride=2))
        self.gconv_layer_3 = nn.Sequential(GatedConv(4 * c, 4 * c, 3), GatedConv(4 * c, 4 * c, 3))
        self.gconv_layer_4 = nn.Sequential(*(GatedConv(4 * c, 4 * c, 3, dilation=d) for d in (2, 4, 8, 16)))
        self.gconv_layer_5 = nn.Sequential(GatedConv(4 * c, 4 * c, 3), GatedConv(4 * c, 4 * c, 3),
                                           GatedUpConv(4 * c, 2 * c, 3))
        self.gconv_layer_6 = nn.Sequential(GatedConv(2 * c, 2 * c, 3), GatedUpConv(2 * c, c, 3))
        self.gconv_layer_7 = nn.Sequential(GatedConv(c, c, 3), GatedConv(c, c // 2, 3), GatedConv(c // 2, 1, 3))
        # The official model also registers the stages as one Sequential (its plain, skip-less
        # variant runs it); it holds the same modules, so only the state dict sees it.
        self.generator = nn.Sequential(self.gconv_layer_1, self.gconv_layer_2, self.gconv_layer_3,
                                       self.gconv_layer_4, self.gconv_layer_5, self.gconv_layer_6,
                                       self.gconv_layer_7)

    def check_extra_inputs(self, extra: Mapping[str, Tensor | None], rgb: Tensor) -> None:
        """The base checks, the channels of each keyword input, and ``missing_guidance="error"``."""
        super().check_extra_inputs(extra, rgb)
        for name, channels in self.extra_channels.items():
            value = extra.get(name)
            if value is None and self.missing_guidance == "error":
                raise ValueError(f"{name} not given and missing_guidance='error'; pass {name}= (see "
                                 f"dmzoo.models.comparison.huang.{name}_from_png) or build with "
                                 "missing_guidance='zeros'")
            if value is not None and value.shape[1] != channels:
                raise ValueError(f"{name} must have {channels} channel(s) (the official loader's normalised "
                                 f"PNG), got {value.shape[1]}")

    def _guidance(self, name: str, value: Tensor | None, like: Tensor) -> Tensor:
        if value is not None:
            return value
        if not self._warned_missing:
            warnings.warn(f"{type(self).__name__} got no {name}: it receives zeros (the PNG values 90 and "
                          "127.5) for the missing normals / boundary, an adaptation of the paper's input, "
                          "which has Zhang & Funkhouser's estimates", UserWarning, stacklevel=4)
            self._warned_missing = True
        return like.new_zeros(like.shape[0], self.extra_channels[name], *like.shape[-2:])

    def official(self, rgb: Tensor, depth: Tensor, mask: Tensor, normals: Tensor | None = None,
                 boundary: Tensor | None = None) -> dict[str, Tensor]:
        """``{"depth": N x 1 x H x W metres}`` from the official 9-channel feature."""
        feature = torch.cat([rgb, depth, self._guidance("normals", normals, depth),
                             self._guidance("boundary", boundary, depth), (mask > 0).to(depth.dtype)],
                            dim=1)
        out1 = self.gconv_layer_1(feature)
        out2 = self.gconv_layer_2(out1)
        out4 = self.gconv_layer_4(self.gconv_layer_3(out2)) + out2
        out5 = self.gconv_layer_5(out4) + out1
        return {"depth": self.gconv_layer_7(self.gconv_layer_6(out5))}


@register_model("huang2019")
def huang2019(pretrained: bool | str = False, **overrides) -> HuangNet:
    """Huang et al. 2019 (:class:`HuangNet`); trained weights come with a pretrained tag."""
    if pretrained:
        raise ValueError("huang2019 has no encoder start to load; for the authors' trained weights use the "
                         "pretrained tag 'huang2019.mp3d' (dmzoo.create_model('huang2019.mp3d', "
                         "pretrained=True)), or pass checkpoint_path= a release file")
    return HuangNet(**overrides)
