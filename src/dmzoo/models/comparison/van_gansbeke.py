"""Van Gansbeke et al. 2019, "Sparse and noisy LiDAR completion with RGB guidance and uncertainty" (MVA 2019).

Registered as ``van_gansbeke2019``. The network is the official ``uncertainty_net(in_channels=4)``
(wvangansbeke/Sparse-Depth-Completion @ a01ac3c), 2,545,140 parameters, written for dmzoo from
the paper and the official state dict's keys and shapes; the official code was only run, to make
the test fixture (``scripts/comparison_reference_van_gansbeke.py``).

- **Global branch** (``depthnet``): an ERFNet encoder-decoder on ``cat(depth_m, rgb * 255)``
  (depth first, RGB 0-255, no normalisation; batch norms with eps 1e-3). Its three output maps
  are the **guidance map** (``global_features``), the global **depth** (``precise_depth``,
  metres) and the global **confidence** logit.
- **Local branch**: the sensor depth and the guidance map through a 3x3 convolution and **two
  stacked hourglasses** that take the global decoder's features at 1/2 and 1/4 resolution (the
  first concatenates them, the second adds the first hourglass's features), then a head giving
  the local **depth** (metres) and **confidence** logit (``lidar_out``, 2 channels).
- **Late fusion** (``out``, metres): a softmax over the two confidence logits weighs the global
  and the local depth per pixel.

The official test clamps ``out`` to [0, :data:`TEST_MAX_DEPTH`] metres; :meth:`official` does
not (the outputs are as the official network returns them), the recipes may
(:attr:`VanGansbeke2019.test_max_depth`). H and W must be multiples of 8 (the ERFNet encoder
halves them three times); :class:`~dmzoo.models.comparison.ComparisonNet` pads to that.

Licences: the official code and its released weights (the trained KITTI model) are CC BY-NC 4.0
(non-commercial), and so is the Cityscapes ERFNet that the official training starts from (Romera
et al.'s ``erfnet_pretrained.pth``, see :func:`load_erfnet_start`). This port is dmzoo's own code.
"""
from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from dmzoo.checkpoint_io import read_checkpoint
from dmzoo.models.comparison.base import DEFAULT_MIN_DEPTH, ComparisonNet
from dmzoo.models.registry import register_model

__all__ = ["ERFNET_BN_EPS", "TEST_MAX_DEPTH", "VanGansbeke2019", "load_erfnet_start", "van_gansbeke2019"]

#: Batch-norm eps of the ERFNet global branch (the hourglasses keep PyTorch's 1e-5).
ERFNET_BN_EPS = 1e-3
#: Metres: the official test clamps the fused depth to [0, this].
TEST_MAX_DEPTH = 85.0
#: The file the official training loads into the global branch (Cityscapes ERFNet).
ERFNET_FILE = "erfnet_pretrained.pth"


class DownsamplerBlock(nn.Module):
    """ERFNet downsampler: a stride-2 3x3 convolution beside a 2x2 max pool, concatenated, BN, ReLU."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels - in_channels, 3, stride=2, padding=1)
        self.bn = nn.BatchNorm2d(out_channels, eps=ERFNET_BN_EPS)

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(self.bn(torch.cat([self.conv(x), F.max_pool2d(x, 2)], 1)))


class NonBottleneck1D(nn.Module):
    """ERFNet residual block: two factorised (3x1 then 1x3) convolutions, the second dilated.

    Spatial dropout (train mode only) follows the second batch norm where ``dropout`` > 0.
    """

    def __init__(self, channels: int, dilation: int = 1, dropout: float = 0.0) -> None:
        super().__init__()
        self.conv3x1_1 = nn.Conv2d(channels, channels, (3, 1), padding=(1, 0))
        self.conv1x3_1 = nn.Conv2d(channels, channels, (1, 3), padding=(0, 1))
        self.bn1 = nn.BatchNorm2d(channels, eps=ERFNET_BN_EPS)
        self.conv3x1_2 = nn.Conv2d(channels, channels, (3, 1), padding=(dilation, 0), dilation=(dilation, 1))
        self.conv1x3_2 = nn.Conv2d(channels, channels, (1, 3), padding=(0, dilation), dilation=(1, dilation))
        self.bn2 = nn.BatchNorm2d(channels, eps=ERFNET_BN_EPS)
        self.dropout = nn.Dropout2d(dropout) if dropout else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        y = F.relu(self.bn1(self.conv1x3_1(F.relu(self.conv3x1_1(x)))))
        y = self.bn2(self.conv1x3_2(F.relu(self.conv3x1_2(y))))
        return F.relu(self.dropout(y) + x)


class UpsamplerBlock(nn.Module):
    """ERFNet upsampler: a stride-2 3x3 transposed convolution (doubles H and W), BN, ReLU."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.ConvTranspose2d(in_channels, out_channels, 3, stride=2, padding=1, output_padding=1)
        self.bn = nn.BatchNorm2d(out_channels, eps=ERFNET_BN_EPS)

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(self.bn(self.conv(x)))


class ERFNetEncoder(nn.Module):
    """ERFNet encoder: 4 -> 16 -> 64 channels (five residual blocks) -> 128 (eight dilated ones), 1/8 size.

    ``output_conv`` is ERFNet's encoder-only classifier: it is in the official state dict and
    the parameter count but not in the forward, so it never receives a gradient. It is frozen
    (``requires_grad`` off): DDP, which waits for the gradient of every trainable parameter,
    would otherwise leave the gradients of its bucket unreduced.
    """

    def __init__(self, in_channels: int = 4, out_channels: int = 3) -> None:
        super().__init__()
        self.initial_block = DownsamplerBlock(in_channels, 16)
        self.layers = nn.ModuleList(
            [DownsamplerBlock(16, 64)]
            + [NonBottleneck1D(64, 1, 0.03) for _ in range(5)]
            + [DownsamplerBlock(64, 128)]
            + [NonBottleneck1D(128, dilation, 0.3) for _ in range(2) for dilation in (2, 4, 8, 16)])
        self.output_conv = nn.Conv2d(128, out_channels, 1).requires_grad_(False)

    def forward(self, x: Tensor) -> Tensor:
        x = self.initial_block(x)
        for layer in self.layers:
            x = layer(x)
        return x


class ERFNetDecoder(nn.Module):
    """ERFNet decoder: 128 -> 64 (1/4 size) -> 32 (1/2 size) channels -> the three output maps at full size.

    Returns the maps and the features after the 32- and the 64-channel stages, which guide the
    local branch's hourglasses.
    """

    def __init__(self, out_channels: int = 3) -> None:
        super().__init__()
        self.layer1 = UpsamplerBlock(128, 64)
        self.layer2 = NonBottleneck1D(64)
        self.layer3 = NonBottleneck1D(64)
        self.layer4 = UpsamplerBlock(64, 32)
        self.layer5 = NonBottleneck1D(32)
        self.layer6 = NonBottleneck1D(32)
        self.output_conv = nn.ConvTranspose2d(32, out_channels, 2, stride=2)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        quarter = self.layer3(self.layer2(self.layer1(x)))
        half = self.layer6(self.layer5(self.layer4(quarter)))
        return self.output_conv(half), half, quarter


class ERFNet(nn.Module):
    """The global branch: ERFNet encoder and decoder (see the module docstring)."""

    def __init__(self, in_channels: int = 4, out_channels: int = 3) -> None:
        super().__init__()
        self.encoder = ERFNetEncoder(in_channels, out_channels)
        self.decoder = ERFNetDecoder(out_channels)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        return self.decoder(self.encoder(x))


def _conv3x3(in_channels: int, out_channels: int, stride: int = 1) -> nn.Sequential:
    """A bias-free 3x3 convolution, inside a Sequential as the official state dict nests it."""
    return nn.Sequential(nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False))


def _up(in_channels: int, out_channels: int, relu: bool) -> nn.Sequential:
    """A bias-free stride-2 3x3 transposed convolution (doubles H and W) and BN (eps 1e-5), then ReLU if asked."""
    layers = [nn.ConvTranspose2d(in_channels, out_channels, 3, stride=2, padding=1, output_padding=1, bias=False),
              nn.BatchNorm2d(out_channels)]
    return nn.Sequential(*layers, nn.ReLU()) if relu else nn.Sequential(*layers)


class Hourglass(nn.Module):
    """One hourglass of the local branch: two stride-2 stages down to 1/4 size, two transposed convolutions up.

    Each stage merges a guiding feature map of its own size after its second convolution: the
    first hourglass (``merge="concat"``) concatenates the global decoder's features (32 channels
    at 1/2, 64 at 1/4) and so widens to 64 and 128 channels; the second (``merge="add"``) opens
    with batch-normed convolutions of those widths and adds the first hourglass's merged maps.
    Returns the output (``channels`` at full size) and the two merged maps.
    """

    def __init__(self, channels: int = 32, merge: str = "concat") -> None:
        super().__init__()
        if merge not in ("concat", "add"):
            raise ValueError(f"Hourglass merge must be 'concat' (first hourglass) or 'add' (second), got {merge!r}")
        self.merge = merge
        c = channels
        if merge == "concat":
            self.conv1 = nn.Sequential(_conv3x3(c, c, 2), nn.ReLU())
            self.conv2 = _conv3x3(c, c)
            self.conv3 = nn.Sequential(_conv3x3(2 * c, 2 * c, 2), nn.ReLU())
            self.conv4 = nn.Sequential(_conv3x3(2 * c, 2 * c))
        else:
            self.conv1 = nn.Sequential(_conv3x3(c, 2 * c, 2), nn.BatchNorm2d(2 * c), nn.ReLU())
            self.conv2 = _conv3x3(2 * c, 2 * c)
            self.conv3 = nn.Sequential(_conv3x3(2 * c, 2 * c, 2), nn.BatchNorm2d(2 * c), nn.ReLU())
            self.conv4 = nn.Sequential(_conv3x3(2 * c, 4 * c))
        self.conv5 = _up(4 * c, 2 * c, relu=True)
        self.conv6 = _up(2 * c, c, relu=False)

    def _merge(self, x: Tensor, guide: Tensor) -> Tensor:
        return torch.cat([F.relu(x), guide], 1) if self.merge == "concat" else F.relu(x + guide)

    def forward(self, x: Tensor, half: Tensor, quarter: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        half = self._merge(self.conv2(self.conv1(x)), half)
        quarter = self._merge(self.conv4(self.conv3(half)), quarter)
        return self.conv6(self.conv5(quarter)), half, quarter


class VanGansbeke2019(ComparisonNet):
    """Van Gansbeke et al.'s network: ERFNet global branch, hourglass local branch, confidence fusion.

    Outputs (:meth:`official`, N x C x H x W): ``out`` (fused depth, metres, the test output),
    ``lidar_out`` (local depth in metres and confidence logit), ``precise_depth`` (global depth,
    metres) and ``global_features`` (the guidance map). The official code and weights are
    CC BY-NC 4.0 (non-commercial); the official training trains every parameter at one rate, so
    :meth:`parameter_groups` keeps the single default group.

    Args:
        min_depth, max_depth: metres; the main output is clamped to [min_depth, max_depth] before
            its log (max_depth None: no cap; the official KITTI test caps at :data:`TEST_MAX_DEPTH`).
    """

    family = "Van Gansbeke et al."
    paper = ("W. Van Gansbeke, D. Neven, B. De Brabandere, L. Van Gool, \"Sparse and noisy LiDAR "
             "completion with RGB guidance and uncertainty\", MVA 2019")
    code_licence = "CC BY-NC 4.0 (non-commercial)"
    weights_licence = "CC BY-NC 4.0 (non-commercial)"
    multiple = 8
    main_output = "out"
    extra_inputs = ()
    summary = "ERFNet global branch and two-hourglass local branch, fused by learned confidences"
    official_parameters = 2_545_140
    official_code = "wvangansbeke/Sparse-Depth-Completion @ a01ac3c (main.py)"
    official_loss = "gansbeke_mse"
    start_name = "Cityscapes ERFNet weights in the global branch"
    start_source = ("dmzoo's choice: the official KITTI training starts the global branch from Cityscapes ERFNet "
                    "weights; the paper does not say whether its Matterport3D and NYUv2 runs did "
                    "(model.init_args.pretrained: path to erfnet_pretrained.pth)")
    #: Metres: the official test clamps ``out`` to [0, this]; :meth:`official` does not.
    test_max_depth = TEST_MAX_DEPTH

    def __init__(self, min_depth: float = DEFAULT_MIN_DEPTH, max_depth: float | None = None) -> None:
        super().__init__(min_depth, max_depth)
        self.depthnet = ERFNet(in_channels=4, out_channels=3)
        self.convbnrelu = nn.Sequential(_conv3x3(2, 32), nn.ReLU())
        self.hourglass1 = Hourglass(32, merge="concat")
        self.hourglass2 = Hourglass(32, merge="add")
        self.fuse = nn.Sequential(_conv3x3(32, 32), nn.ReLU(), nn.Conv2d(32, 2, 3, padding=1))

    def official(self, rgb: Tensor, depth: Tensor, mask: Tensor, **extra: Tensor) -> dict[str, Tensor]:
        """The official forward on ``cat(depth_m, rgb * 255)``; the mask is the depth's zeros, unused here."""
        maps, half, quarter = self.depthnet(torch.cat([depth, rgb * 255], 1))
        global_features, precise_depth, global_conf = maps[:, 0:1], maps[:, 1:2], maps[:, 2:3]
        stem = self.convbnrelu(torch.cat([depth, global_features], 1))
        x, half, quarter = self.hourglass1(stem, half, quarter)
        x, _, _ = self.hourglass2(x + stem, half, quarter)
        lidar_out = self.fuse(x + stem)
        local_depth, local_conf = lidar_out[:, 0:1], lidar_out[:, 1:2]
        weight_local, weight_global = torch.softmax(torch.cat([local_conf, global_conf], 1), 1).chunk(2, 1)
        out = weight_global * precise_depth + weight_local * local_depth
        return {"out": out, "lidar_out": lidar_out, "precise_depth": precise_depth,
                "global_features": global_features}


def load_erfnet_start(model: VanGansbeke2019, path: str | os.PathLike) -> list[str]:
    """Load a Cityscapes ERFNet state dict (the official ``erfnet_pretrained.pth``) into the global branch.

    As the official training does, keys lose a leading ``module.`` (the file was saved from
    ``DataParallel``; the official code cuts 7 characters whatever they are) and every tensor
    whose key and shape match the global branch is copied; the rest keep their initialisation.
    With the ERFNet authors' Cityscapes file (keys ``module.encoder.*`` and
    ``module.decoder.layers.<i>.*``) that is the encoder but its 3-channel input convolution and
    its 20-class head: the file's decoder is named ``layers.<i>``, not ``layer<i>`` as here,
    and so, as in the official training, it is not loaded. Returns the loaded keys.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"Cityscapes ERFNet weights {str(path)!r} not found: download {ERFNET_FILE} (the model "
            "'pretrained on Cityscapes' linked in the README of wvangansbeke/Sparse-Depth-Completion; "
            "CC BY-NC 4.0) and pass its path as pretrained=..., or pretrained=False for a random start")
    state = read_checkpoint(path, what="Cityscapes ERFNet weights")
    if not isinstance(state, dict) or not all(isinstance(v, Tensor) for v in state.values()):
        raise ValueError(f"{str(path)!r} is not a state dict of tensors (it holds a {type(state).__name__}); "
                         f"pass the ERFNet state dict {ERFNET_FILE}")
    target = model.depthnet.state_dict()
    fits = {}
    for key, value in state.items():
        name = key.removeprefix("module.")
        if name in target and value.shape == target[name].shape:
            fits[name] = value
    if not fits:
        raise ValueError(f"{str(path)!r} holds no ERFNet tensor of the global branch's keys and shapes "
                         f"(e.g. 'module.encoder.layers.0.conv.weight' of shape "
                         f"{tuple(target['encoder.layers.0.conv.weight'].shape)}); pass {ERFNET_FILE}")
    model.depthnet.load_state_dict(fits, strict=False)
    return sorted(fits)


@register_model("van_gansbeke2019")
def van_gansbeke2019(pretrained: bool | str | os.PathLike = False, **overrides) -> VanGansbeke2019:
    """Van Gansbeke et al. 2019 (``min_depth`` and ``max_depth`` may be overridden).

    ``pretrained``: ``False`` (random weights), or the path of the Cityscapes ERFNet state dict
    (``erfnet_pretrained.pth``), which fills the global branch as the official training starts
    (:func:`load_erfnet_start`). The trained KITTI model is a pretrained tag.
    """
    if pretrained is True:
        raise ValueError(
            "van_gansbeke2019 has no default weights: for the authors' trained KITTI model use "
            "create_model('van_gansbeke2019.kitti', pretrained=True); for the official training start "
            f"pass pretrained='path/to/{ERFNET_FILE}' (the Cityscapes ERFNet, loaded into the global branch)")
    model = VanGansbeke2019(**overrides)
    if pretrained:
        load_erfnet_start(model, pretrained)
    return model
