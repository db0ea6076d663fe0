"""The EfficientNet encoder of DM-LRN, tapped at strides 4, 8, 16 and 32.

Two builds share this class (see ``docs/models.md``):

- ``authors`` (the default): timm's TF-ported ``tf_efficientnet_bX`` ("same" padding, batch norm
  eps 1e-3, momentum 0.01, drop-connect rising to 0.2), an extra 7x7 stem convolution that maps
  the 4 or 5 input channels to RGB in front of the ImageNet stem, and taps after the authors'
  fixed block counts. This is the function of the authors' released checkpoints.
- ``timm``: timm's ``efficientnet_bX`` with its stem adapted to the extra channels by
  ``in_chans`` and taps at the stage ends.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import timm
import torch
import torch.nn.functional as F
from timm.layers import Conv2dSame
from timm.models import adapt_input_conv
from torch import nn

from dmzoo.checkpoint_io import read_checkpoint
from dmzoo.models.authors import (convert_efficientnet_pytorch_state_dict, is_authors_checkpoint,
                                  is_efficientnet_pytorch_state_dict)
from dmzoo.models.pretrained import IMAGENET_FILES, download_imagenet_start
from dmzoo.ops import in_graph

#: Channels of the four taps (strides 4, 8, 16, 32) of each backbone.
ENCODER_CHANNELS: dict[int, tuple[int, int, int, int]] = {
    0: (24, 40, 112, 320),
    1: (24, 40, 112, 320),
    2: (24, 48, 120, 352),
    3: (32, 48, 136, 384),
    4: (32, 56, 160, 448),
}
ENCODER_STRIDES = (4, 8, 16, 32)
#: The authors' taps: 1-based counts of blocks, over the flat block list, after which a feature
#: map is taken. For B1..B4 they are the stage ends; for B0 the stride-8 and stride-16 taps come
#: after the first block of their stage.
AUTHORS_TAPS: dict[int, tuple[int, int, int, int]] = {
    0: (3, 4, 9, 16),
    1: (5, 8, 16, 23),
    2: (5, 8, 16, 23),
    3: (5, 8, 18, 26),
    4: (6, 10, 22, 32),
}


def backbone_index(name: str) -> int:
    """The B-number of a timm EfficientNet name (``tf_efficientnet_b4`` -> 4)."""
    suffix = name.rsplit("_b", 1)[-1]
    if not suffix.isdigit() or int(suffix) not in ENCODER_CHANNELS:
        raise ValueError(f"unsupported encoder {name!r}; use efficientnet_b0..b4 or "
                         "tf_efficientnet_b0..b4")
    return int(suffix)


def same_padding(size, kernel: int, stride: int, dilation: int = 1):
    """TensorFlow's total "same" padding of one axis, ``max((ceil(n/s) - 1) s + (k - 1) d + 1 - n, 0)``.

    ``(ceil(n/s) - 1) s - n`` is ``(-n) mod s - s``, and the maximum matters only for kernels
    smaller than the stride. The result is the same for an int, a symbolic int (ONNX export) or
    a traced size tensor (TorchScript), and the short expression keeps exports fast.
    """
    total = (-size) % stride - stride + (kernel - 1) * dilation + 1
    if (kernel - 1) * dilation + 1 >= stride:
        return total
    return total.clamp(min=0) if isinstance(total, torch.Tensor) else torch.sym_max(total, 0)


class TFSameConv2d(nn.Conv2d):
    """A convolution with TensorFlow's "same" padding (the odd pixel goes right and bottom).

    It computes what timm's ``Conv2dSame`` computes, with :func:`same_padding`: timm's
    ``math.ceil`` of a division made the ONNX export of the TF EfficientNet with dynamic sizes
    about ten times slower.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        (kh, kw), (sh, sw), (dh, dw) = self.kernel_size, self.stride, self.dilation
        pad_h = same_padding(x.shape[-2], kh, sh, dh)
        pad_w = same_padding(x.shape[-1], kw, sw, dw)
        x = F.pad(x, (pad_w // 2, pad_w - pad_w // 2, pad_h // 2, pad_h - pad_h // 2))
        return self._conv_forward(x, self.weight, self.bias)  # padding 0, set at construction


def use_tf_same_conv(model: nn.Module) -> None:
    """Replace every timm ``Conv2dSame`` in ``model`` by a :class:`TFSameConv2d` with its weights."""
    for module in list(model.modules()):
        for name, child in list(module.named_children()):
            if type(child) is Conv2dSame:
                conv = TFSameConv2d(child.in_channels, child.out_channels, child.kernel_size,
                                    child.stride, 0, child.dilation, child.groups,
                                    child.bias is not None)
                conv.weight, conv.bias = child.weight, child.bias
                setattr(module, name, conv)


class CPUAutocastFP32:
    """Mixin for a depthwise convolution: under CPU autocast it computes in fp32.

    On the CPU, oneDNN's bf16 backward of a depthwise convolution is several times slower than its
    fp32 one, while the two forwards cost about the same (``benchmarks/training_levers.py``).
    So under CPU autocast these layers take an fp32 input and return the autocast dtype: the
    step is faster, and the layer is computed more precisely, not less. Elsewhere (fp32, a GPU)
    nothing changes.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.device.type == "cpu" and torch.is_autocast_enabled("cpu"):
            with torch.autocast("cpu", enabled=False):
                return super().forward(x.float()).to(torch.get_autocast_dtype("cpu"))
        return super().forward(x)


def depthwise_weight_grad_3x3(x: torch.Tensor, grad: torch.Tensor, kernel: int,
                              stride: tuple[int, int], padding: tuple[int, int]) -> torch.Tensor:
    """The weight gradient of a ``kernel`` x ``kernel`` depthwise convolution, as 3 x 3 ones.

    ``grad_w[c, i, j]`` sums ``x_padded[n, c, s h + i, s w + j] grad[n, c, h, w]``; the 3 x 3
    block of the filter at offset ``(a, b)`` is thus the weight gradient of a 3 x 3 depthwise
    convolution (no padding) of ``x_padded`` cropped from row ``a`` and column ``b``. Blocks
    at offsets 0, 3, ... and ``kernel - 3`` cover the filter (they overlap for ``kernel = 5``).
    """
    channels, (sh, sw), (ph, pw) = x.shape[1], stride, padding
    padded = F.pad(x, (pw, pw, ph, ph))
    height, width = grad.shape[-2:]
    probe = x.new_empty(channels, 1, 3, 3)  # the 3 x 3 weight: only its shape is read
    offsets = sorted({*range(0, kernel - 3, 3), kernel - 3})
    weight_grad = x.new_empty(channels, 1, kernel, kernel)
    for a in offsets:
        for b in offsets:
            crop = padded[..., a:a + sh * (height - 1) + 3, b:b + sw * (width - 1) + 3]
            block = torch.ops.aten.convolution_backward(
                grad, crop, probe, None, stride, (0, 0), (1, 1), False, (0, 0), channels,
                (False, True, False))[1]
            weight_grad[..., a:a + 3, b:b + 3] = block
    return weight_grad


class _DepthwiseConv2d3x3WeightGrad(torch.autograd.Function):
    """``F.conv2d`` of a depthwise convolution whose weight gradient is :func:`depthwise_weight_grad_3x3`."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None,
                stride: tuple[int, int], padding: tuple[int, int]) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        ctx.stride, ctx.padding, ctx.has_bias = stride, padding, bias is not None
        return F.conv2d(x, weight, bias, stride, padding, 1, weight.shape[0])

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x, weight = ctx.saved_tensors
        grad_input = grad_weight = grad_bias = None
        if ctx.needs_input_grad[0]:
            grad_input = torch.ops.aten.convolution_backward(
                grad, x, weight, None, ctx.stride, ctx.padding, (1, 1), False, (0, 0),
                weight.shape[0], (True, False, False))[0]
        if ctx.needs_input_grad[1]:
            grad_weight = depthwise_weight_grad_3x3(x, grad, weight.shape[-1], ctx.stride, ctx.padding)
        if ctx.has_bias and ctx.needs_input_grad[2]:
            grad_bias = grad.sum((0, 2, 3))
        return grad_input, grad_weight, grad_bias, None, None


#: Output pixels per image up to which :class:`CPUWeightGrad3x3` takes the 3 x 3 blocks: on a
#: 2-core AVX-512 Xeon they beat oneDNN's kernel on maps up to 16 x 20 (most at 8 x 10) and lose
#: from 32 x 40 on, where oneDNN's grouped kernel does well (``benchmarks/train_step.py``).
WEIGHT_GRAD_3X3_MAX_PIXELS = 512


class CPUWeightGrad3x3:
    """Mixin for a depthwise ``nn.Conv2d``: on the CPU its weight gradient is computed as 3 x 3 ones.

    oneDNN has a depthwise kernel for the weight gradient of a 3 x 3 depthwise convolution
    only; a 5 x 5 one (EfficientNet's later stages) runs its generic grouped kernel, several
    times slower than the forward at the small, wide maps of strides 16 and 32.
    :func:`depthwise_weight_grad_3x3` gives the same gradient from the fast kernel; it is
    taken where the output map has at most :data:`WEIGHT_GRAD_3X3_MAX_PIXELS` pixels. The
    function, its input gradient and the other paths (no gradient, a GPU, other dtypes,
    graphs being recorded) are unchanged.
    """

    def _conv_forward(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        if (x.device.type == "cpu" and x.dtype == weight.dtype == torch.float32
                and torch.is_grad_enabled() and weight.requires_grad and not in_graph()
                and weight.shape[-1] == weight.shape[-2] > 3 and self.dilation == (1, 1)
                and self.padding_mode == "zeros" and not isinstance(self.padding, str)):
            (ph, pw), (sh, sw), kernel = self.padding, self.stride, weight.shape[-1]
            pixels = ((x.shape[-2] + 2 * ph - kernel) // sh + 1) * ((x.shape[-1] + 2 * pw - kernel) // sw + 1)
            if pixels <= WEIGHT_GRAD_3X3_MAX_PIXELS:
                return _DepthwiseConv2d3x3WeightGrad.apply(x, weight, bias, self.stride, self.padding)
        return super()._conv_forward(x, weight, bias)


class DepthwiseConv2d(CPUAutocastFP32, CPUWeightGrad3x3, nn.Conv2d):
    """A depthwise ``nn.Conv2d``: fp32 under CPU autocast, its CPU weight gradient as 3 x 3 ones."""


class TFSameDepthwiseConv2d(CPUAutocastFP32, CPUWeightGrad3x3, TFSameConv2d):
    """A depthwise :class:`TFSameConv2d`: fp32 under CPU autocast, its CPU weight gradient as 3 x 3 ones."""


def use_fp32_depthwise(model: nn.Module) -> None:
    """Make every depthwise convolution of ``model`` compute in fp32 under CPU autocast.

    The layers keep their parameters and names, so state dicts are unchanged.
    """
    for module in list(model.modules()):
        for name, child in list(module.named_children()):
            kind = {nn.Conv2d: DepthwiseConv2d, TFSameConv2d: TFSameDepthwiseConv2d}.get(type(child))
            if kind is None or not 1 < child.groups == child.in_channels == child.out_channels:
                continue
            conv = kind(child.in_channels, child.out_channels, child.kernel_size, child.stride,
                        child.padding, child.dilation, child.groups, child.bias is not None,
                        child.padding_mode)
            conv.weight, conv.bias = child.weight, child.bias
            setattr(module, name, conv)


class InputStem(nn.Module):
    """The authors' extra stem: conv 7x7 (``in_chans`` -> 3, bias) + BatchNorm + ReLU.

    It maps RGB + depth (+ mask) to a 3-channel image for the ImageNet RGB stem behind it.
    """

    def __init__(self, in_chans: int, bn_momentum: float = 0.1) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_chans, 3, 7, padding=3)
        self.bn = nn.BatchNorm2d(3, momentum=bn_momentum)
        self.act = nn.ReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class EfficientNetEncoder(nn.Module):
    """A timm EfficientNet returning four feature maps, at strides 4, 8, 16 and 32.

    Args:
        name: timm model name, ``tf_efficientnet_bX`` (the authors') or ``efficientnet_bX``.
        in_chans: input channels (4 for RGB + depth, 5 with the mask).
        pretrained: ``False`` (random init); ``True``: ImageNet weights, for ``tf_efficientnet_bX``
            the authors' start (EfficientNet-PyTorch's release file, downloaded into the torch
            hub cache), for ``efficientnet_bX`` timm's; ``"timm"`` or ``"timm:<name>.<tag>"``
            (e.g. ``"timm:tf_efficientnet_b4.in1k"``): timm's hub weights, its default tag or
            that one; or the path of a local EfficientNet-PyTorch or timm state dict of ``name``.
            The 7x7 ``stem`` always starts random.
        stem: ``"conv7x7"`` puts the authors' :class:`InputStem` in front of the RGB stem;
            ``"in_chans"`` widens timm's stem to ``in_chans`` (pretrained filters repeated and
            rescaled).
        taps: ``"authors"`` (:data:`AUTHORS_TAPS`), ``"stages"`` (the ends of the stride-4, 8,
            16 and 32 stages, timm's ``features_only`` taps) or four explicit 1-based block counts.
        drop_path_rate: drop-connect rate of the last block, rising linearly from 0 (0.2).
        bn_momentum: momentum of the encoder's batch norms, ``None`` for timm's 0.1 (0.01).
    """

    def __init__(self, name: str = "tf_efficientnet_b0", in_chans: int = 4,
                 pretrained: bool | str | Path = False, stem: str = "conv7x7",
                 taps: str | Sequence[int] = "authors", drop_path_rate: float = 0.2,
                 bn_momentum: float | None = 0.01) -> None:
        super().__init__()
        if stem not in ("conv7x7", "in_chans"):
            raise ValueError(f"stem must be 'conv7x7' or 'in_chans', got {stem!r}")
        index = backbone_index(name)
        bn = {} if bn_momentum is None else {"bn_momentum": bn_momentum}
        body_chans = 3 if stem == "conv7x7" else in_chans
        body = self._create(name, body_chans, pretrained, drop_path_rate=drop_path_rate, **bn)
        use_tf_same_conv(body)
        use_fp32_depthwise(body)
        self.stem = InputStem(in_chans, bn_momentum or 0.1) if stem == "conv7x7" else nn.Identity()
        self.conv_stem, self.bn1, self.blocks = body.conv_stem, body.bn1, body.blocks
        stage_ends = torch.tensor([len(s) for s in self.blocks]).cumsum(0).tolist()
        if taps == "authors":
            taps = AUTHORS_TAPS[index]
        elif taps == "stages":
            taps = (stage_ends[1], stage_ends[2], stage_ends[4], stage_ends[6])
        self.taps = tuple(int(t) for t in taps)
        if len(self.taps) != 4 or sorted(set(self.taps)) != list(self.taps) or not (
                1 <= self.taps[0] and self.taps[-1] <= stage_ends[-1]):
            raise ValueError(f"taps must be four increasing block counts in 1..{stage_ends[-1]} "
                             f"(or 'authors' / 'stages'), got {taps!r}")
        self.in_chans = in_chans
        flat = [block for stage in self.blocks for block in stage]
        self.channels = tuple(self._out_channels(flat[t - 1]) for t in self.taps)
        self.strides = ENCODER_STRIDES

    @staticmethod
    def _out_channels(block: nn.Module) -> int:
        last_bn = [m for m in block.modules() if isinstance(m, nn.BatchNorm2d)][-1]
        return last_bn.num_features

    @staticmethod
    def _create(name: str, in_chans: int, pretrained: bool | str | Path, **kwargs) -> nn.Module:
        if pretrained is True:
            # The authors' start for their TF-padded family; timm's hub weights for timm's own.
            pretrained = (download_imagenet_start(backbone_index(name))
                          if name.startswith("tf_") else "timm")
        if isinstance(pretrained, str) and (pretrained == "timm" or pretrained.startswith("timm:")):
            return _timm_hub_model(name, pretrained, in_chans, **kwargs)
        model = timm.create_model(name, pretrained=False, in_chans=in_chans, **kwargs)
        if pretrained:
            _load_body(model, Path(pretrained), name, in_chans)
        return model

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Return the feature maps after blocks ``taps`` (sizes about H / 4, ..., H / 32)."""
        x = self.bn1(self.conv_stem(self.stem(x)))
        features, count = [], 0
        for stage in self.blocks:
            for block in stage:
                x = block(x)
                count += 1
                if count in self.taps:
                    features.append(x)
                    if count == self.taps[-1]:
                        return features
        return features


def _timm_hub_model(name: str, spec: str, in_chans: int, **kwargs) -> nn.Module:
    """timm's ``name`` with the hub weights ``spec`` names: ``"timm"`` or ``"timm:<name>.<tag>"``."""
    choice = name if spec == "timm" else spec[len("timm:"):]
    tags = timm.list_pretrained(f"{name}.*")
    if choice.partition(".")[0] != name or ("." in choice and choice not in tags):
        raise ValueError(f"pretrained={spec!r} does not name hub weights of this encoder, {name!r}: "
                         f"pass 'timm' (timm's default tag) or 'timm:<name>.<tag>', one of {tags}")
    try:
        return timm.create_model(choice, pretrained=True, in_chans=in_chans, **kwargs)
    except (OSError, RuntimeError, ConnectionError) as err:
        raise RuntimeError(
            f"could not download timm's ImageNet weights {choice!r} ({type(err).__name__}: "
            f"{err}). Without network access, pass a local timm state dict instead: "
            f"create_model(..., pretrained='path/to/{name}.pth'), or pretrained=False "
            "for random initialisation.") from err


def _efficientnet_pytorch_backbone(state: dict) -> int | None:
    """The B-number of an EfficientNet-PyTorch state dict, from its block count and last width."""
    blocks = {int(k.split(".")[1]) for k in state
              if k.startswith("_blocks.") and k.split(".")[1].isdigit()}
    last = state.get(f"_blocks.{max(blocks, default=0)}._project_conv.weight")
    width = last.shape[0] if isinstance(last, torch.Tensor) else None
    return next((b for b in ENCODER_CHANNELS
                 if (AUTHORS_TAPS[b][-1], ENCODER_CHANNELS[b][-1]) == (len(blocks), width)), None)


def _load_body(model: nn.Module, path: Path, name: str, in_chans: int) -> None:
    """Load the encoder body of a local file: an EfficientNet-PyTorch or a timm state dict.

    The format is told by the keys. Only the body is used (a classifier head may be absent or
    of another size); any other key left over, missing or of another shape is an error naming
    ``path``. Batch-norm ``num_batches_tracked`` counters may be absent.
    """
    index = backbone_index(name)
    if not path.is_file():
        raise FileNotFoundError(
            f"pretrained weights file {str(path)!r} does not exist; pass EfficientNet-PyTorch's "
            f"ImageNet file of B{index} ({IMAGENET_FILES[index]}, the authors' start) or the path "
            f"of a timm state dict for {name!r} (for example one saved with torch.save("
            f"timm.create_model({name!r}, pretrained=True).state_dict(), path))")
    state = read_checkpoint(path, what=f"{name} encoder weights")
    state = state.get("state_dict", state) if isinstance(state, dict) else state
    if not isinstance(state, dict) or not all(isinstance(k, str) for k in state):
        raise ValueError(f"{str(path)!r} is not a state dict (it holds a {type(state).__name__}); "
                         "pass an EfficientNet-PyTorch or a timm state dict")
    if is_authors_checkpoint(state):
        raise ValueError(f"{str(path)!r} is an authors' checkpoint of a whole model, not encoder "
                         f"weights: pass it as create_model(..., checkpoint_path={str(path)!r})")
    unknown: list[str] = []
    note = ""
    if is_efficientnet_pytorch_state_dict(state):
        what = f"an EfficientNet-PyTorch state dict of efficientnet-b{index} ({IMAGENET_FILES[index]})"
        held = _efficientnet_pytorch_backbone(state)
        if held is not None and held != index:
            note = f"; it holds efficientnet-b{held} weights, which fit the B{held} models"
        state, unknown = convert_efficientnet_pytorch_state_dict(
            state, [len(stage) for stage in model.blocks])
    else:
        what = f"a timm state dict of {name!r}"
    if in_chans != 3 and "conv_stem.weight" in state:
        state = dict(state, **{"conv_stem.weight": adapt_input_conv(in_chans, state["conv_stem.weight"])})
    full = model.state_dict()
    expected = {k: v for k, v in full.items() if not k.startswith(("classifier", "conv_head", "bn2"))}
    body = {k: v for k, v in state.items() if k in expected}
    missing = [k for k in expected if k not in body and not k.endswith(".num_batches_tracked")]
    unexpected = unknown + [k for k in state if k not in full]
    wrong = [k for k, v in body.items() if v.shape != expected[k].shape]
    if missing or unexpected or wrong:
        raise ValueError(
            f"{str(path)!r} is not {what}: {len(missing)} keys missing (e.g. {missing[:2]}), "
            f"{len(unexpected)} unexpected (e.g. {unexpected[:2]}), {len(wrong)} of another "
            f"shape (e.g. {wrong[:2]}){note}")
    model.load_state_dict(body, strict=False)
