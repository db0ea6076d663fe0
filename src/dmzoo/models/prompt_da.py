"""Prompt Depth Anything (PromptDA; Lin et al., CVPR 2025, Apache-2.0) as a zoo model.

The network is Hugging Face transformers' ``PromptDepthAnythingForDepthEstimation`` (``pip install
'dmzoo[promptda]'``): a DINOv2 ViT encoder and a DPT decoder into whose four fusion stages the
sensor depth (the "prompt") is added. The wrapper does with torch ops, so that it trains and
exports, what transformers' image processor and post-processing do around it:

- RGB (ImageNet-normalised by the base class) is resized bicubically, with antialiasing, to the
  network's grid: both sides a multiple of the 14-pixel patch, ``image_size`` or else the
  input's own size rounded as ``PromptDepthAnythingImageProcessor(keep_aspect_ratio=True,
  ensure_multiple_of=14)`` rounds it.
- The prompt is the sensor depth in metres at the input's size, 0 where missing. The network
  itself min-max normalises it per image and resizes it to each fusion stage, and returns
  metres (``prediction * (max - min) + min``). A constant prompt is nudged by 1e-6 m at pixel
  (0, 0), as the image processor does, so that the range is not zero.
- The prediction (metres on the network's grid) is resized bicubically to the input's size,
  clamped to ``min_depth`` metres and returned as log depth, as every zoo model returns it.

PromptDA was trained with a dense low-resolution LiDAR prompt; holes (0) in the prompt enter
its normalisation as 0 m.

Random weights (``pretrained=False``): transformers' generic ``PreTrainedModel._init_weights``
draws every convolution's weights from N(0, 0.02), its initialiser for transformer layers, and
zeroes the biases. Each convolution of the DPT decoder then scales its input by about
0.02 * sqrt(fan-in), below 1 for its widths, so the head starts at about 1e-5 (ViT-S) of the
prompt's range, and the ``relative`` head's final ReLU zeroes what is negative of it: the
prediction is the prompt's minimum, 0 m wherever the prompt has a hole, which the ``min_depth``
clamp turns into a constant with zero gradient. So :func:`init_decoder` gives the decoder (neck
and head) PyTorch's default convolution init, scaled to each layer's fan-in, and starts the head
at the middle of the prompt's range; the DINOv2 encoder keeps transformers' init, DINOv2's own.

Export (ONNX, TorchScript) works at one fixed input size, the export's example size (batch 1),
which :mod:`dmzoo.export` picks by itself. The grid is the image processor's Python ``round`` of
the input's size. On symbolic sizes that ``round`` does not convert to ONNX (torch 2.14,
transformers 5.27: "No ONNX function found for <built-in function round>"), and in a TorchScript
trace the sizes are tensors, which have no ``__round__``. So the wrapper computes the grid from
plain ints, and an exported graph keeps the export's grid: the ONNX file takes the example's
N x C x H x W only (ONNX Runtime refuses other shapes), and the TorchScript file resizes any
input to the example's grid. Export one file per input size.
"""
from __future__ import annotations

import logging

import math
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from dmzoo.models.hub import ForeignDepthNet, HubTag, register_hub_tag
from dmzoo.models.pretrained import DownloadError
from dmzoo.models.registry import register_model

__all__ = ["PATCH_SIZE", "PromptDA", "architecture_config", "init_decoder"]

#: DINOv2's patch, pixels: the network's input sides are multiples of it.
PATCH_SIZE = 14
#: Per encoder: DINOv2 width, depth and heads; the four tapped blocks (1-based, PromptDA's
#: ``layer_idxs`` + 1); the DPT neck widths and fusion width (PromptDA's ``model_configs``).
VARIANTS: dict[str, dict[str, Any]] = {
    "vits": dict(hidden_size=384, num_hidden_layers=12, num_attention_heads=6, out_indices=[3, 6, 9, 12],
                 neck_hidden_sizes=[48, 96, 192, 384], fusion_hidden_size=64),
    "vitl": dict(hidden_size=1024, num_hidden_layers=24, num_attention_heads=16, out_indices=[5, 12, 18, 24],
                 neck_hidden_sizes=[256, 512, 1024, 1024], fusion_hidden_size=256),
}
HUB_IDS = {"vits": "depth-anything/prompt-depth-anything-vits-hf",
           "vitl": "depth-anything/prompt-depth-anything-vitl-hf"}
#: The configuration fields that change the function; a hub checkpoint differing in one is flagged.
ARCHITECTURE_FIELDS = ("patch_size", "reassemble_hidden_size", "neck_hidden_sizes", "fusion_hidden_size",
                       "head_hidden_size", "depth_estimation_type", "reassemble_factors")
BACKBONE_FIELDS = ("hidden_size", "num_hidden_layers", "num_attention_heads", "out_indices", "patch_size")


def architecture_config(variant: str) -> dict[str, Any]:
    """The ``PromptDepthAnythingConfig`` arguments of ``variant`` (``vits`` or ``vitl``), without download."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown PromptDA variant {variant!r}; choose one of {sorted(VARIANTS)}")
    spec = VARIANTS[variant]
    backbone = dict(model_type="dinov2", image_size=518, patch_size=PATCH_SIZE, hidden_size=spec["hidden_size"],
                    num_hidden_layers=spec["num_hidden_layers"], num_attention_heads=spec["num_attention_heads"],
                    mlp_ratio=4, out_indices=spec["out_indices"], apply_layernorm=True,
                    reshape_hidden_states=False)
    return dict(backbone_config=backbone, patch_size=PATCH_SIZE, reassemble_hidden_size=spec["hidden_size"],
                neck_hidden_sizes=spec["neck_hidden_sizes"], fusion_hidden_size=spec["fusion_hidden_size"],
                head_hidden_size=32, depth_estimation_type="relative")


def init_decoder(net: nn.Module) -> None:
    """Re-initialise a random PromptDA's decoder so that it trains (see the module doc).

    Every convolution of the neck and the head gets PyTorch's default init (``reset_parameters``),
    and the head's last convolution the bias that puts its output at 0.5, the middle of the
    normalised prompt's range: 0.5 before the ``relative`` head's ReLU, 0 before the ``metric``
    head's sigmoid.
    """
    for module in (*net.neck.modules(), *net.head.modules()):
        if isinstance(module, (nn.Conv2d, nn.ConvTranspose2d)):
            module.reset_parameters()
    with torch.no_grad():
        net.head.conv3.bias.fill_(0.5 if isinstance(net.head.activation2, nn.ReLU) else 0.0)


def multiple_of_patch(value: float) -> int:
    """``value`` rounded to a multiple of the patch (the image processor's rule), at least one patch."""
    rounded = round(value / PATCH_SIZE) * PATCH_SIZE
    return rounded if rounded >= PATCH_SIZE else math.ceil(value / PATCH_SIZE) * PATCH_SIZE


class PromptDA(ForeignDepthNet):
    """Prompt Depth Anything: RGB in [0, 1] and sensor depth in metres in, log depth out (see the module doc).

    Args:
        variant: ``"vits"`` (ViT-S encoder, 25 M parameters) or ``"vitl"`` (ViT-L, 340 M).
        pretrained: ``False`` (random weights), ``True`` (the authors' checkpoint of ``variant``
            from the Hugging Face hub), a hub id, a local folder saved by ``save_pretrained``
            (``config.json`` and weights) or a local weights file (``.safetensors`` or a state dict)
            of the ``variant`` architecture.
        config: ``PromptDepthAnythingConfig`` arguments replacing the variant's (a smaller
            network; the tests build a tiny one). Not with a hub id or folder, which bring their own.
        image_size: (H, W) the network sees, before rounding to multiples of 14 with the aspect
            ratio kept; ``None``: the input's size.
        decoder_lr_scale: learning-rate factor of the decoder (neck and head) against the
            encoder in :meth:`parameter_groups`.
        min_depth: metres the prediction is clamped to before the log.
        **normalization: ``rgb_mean``, ``rgb_std`` (ImageNet by default, as PromptDA).
    """

    family = "PromptDA"
    extra = "promptda"
    #: The network is transformers' code (Apache-2.0), behind dmzoo's wrapper (MIT).
    code_licence = "Apache-2.0 (transformers), MIT (wrapper)"
    #: The PromptDA authors' hub checkpoints (:data:`~dmzoo.models.hub.HUB_TAGS`).
    weights_licence = "Apache-2.0"
    fixed_export_size = ("its patch grid is the input size rounded by Python's round, which a dynamic ONNX "
                         "export cannot translate and a TorchScript trace cannot record")

    def __init__(self, variant: str = "vits", pretrained: bool | str | os.PathLike = False,
                 config: Mapping[str, Any] | None = None, image_size: tuple[int, int] | None = None,
                 decoder_lr_scale: float = 10.0, min_depth: float = 1e-3, **normalization: Any) -> None:
        super().__init__(**normalization)
        transformers = self.require("transformers")
        expected = dict(config) if config is not None else architecture_config(variant)
        if image_size is not None and (len(image_size) != 2 or min(image_size) < 1):
            raise ValueError(f"image_size must be (height, width) in pixels, got {image_size}")
        if not min_depth > 0 or not decoder_lr_scale > 0:
            raise ValueError(f"min_depth and decoder_lr_scale must be positive, got {min_depth}, {decoder_lr_scale}")
        self.variant, self.image_size = variant, None if image_size is None else (int(image_size[0]),
                                                                                   int(image_size[1]))
        self.decoder_lr_scale, self.min_depth = float(decoder_lr_scale), float(min_depth)
        source = HUB_IDS.get(variant) if pretrained is True else pretrained
        if source and not Path(source).is_file():
            if config is not None:
                raise ValueError("config= builds a network of your own; a hub id or folder brings its own "
                                 "config: pass one of them, not both")
            self.net = self._from_pretrained(transformers, str(source))
            self._check_config(transformers.PromptDepthAnythingConfig(**expected))
        else:
            architecture = transformers.PromptDepthAnythingConfig(**expected)
            if source:
                self.net = self._load_file(transformers, architecture, Path(source))
            else:
                self.net = transformers.PromptDepthAnythingForDepthEstimation(architecture)
                init_decoder(self.net)

    def _from_pretrained(self, transformers, source: str) -> nn.Module:
        """``from_pretrained`` of a hub id or folder; an unreachable hub names the offline way.

        The hub's cache is tried first, without the network. Online, huggingface_hub's retry
        warnings are held back: a hub it cannot reach is this one error, not one line per retry.
        """
        model = transformers.PromptDepthAnythingForDepthEstimation
        try:
            return model.from_pretrained(source, local_files_only=True)
        except OSError:
            pass
        retries = logging.getLogger("huggingface_hub.utils._http")
        level = retries.level
        retries.setLevel(logging.ERROR)
        try:
            return model.from_pretrained(source)
        except OSError as error:
            raise DownloadError(
                f"could not load PromptDA weights {source!r} ({type(error).__name__}: {error}). Online, the "
                f"authors' checkpoints are the hub ids {HUB_IDS['vits']!r} and {HUB_IDS['vitl']!r}. Offline, "
                f"download one elsewhere (huggingface-cli download {HUB_IDS.get(self.variant, HUB_IDS['vits'])} "
                "--local-dir promptda) and pass the folder, or its model.safetensors file: "
                f"dmzoo.create_model('prompt_da_{self.variant}', pretrained='promptda')") from error
        finally:
            retries.setLevel(level)

    def _load_file(self, transformers, architecture: Any, path: Path) -> nn.Module:
        """The ``architecture`` with the weights of a file (safetensors, or a state dict read weights-only).

        Loaded through ``from_pretrained``, which maps the hub's key names to the installed
        transformers' (they changed across versions); a key left missing or unexpected is an error.
        """
        from dmzoo.checkpoint_io import CheckpointError, read_checkpoint

        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(os.fspath(path))
        else:
            state = read_checkpoint(path, what="PromptDA weights")
        net, info = transformers.PromptDepthAnythingForDepthEstimation.from_pretrained(
            None, config=architecture, state_dict=state, output_loading_info=True)
        problems = {k: v for k, v in info.items() if k in ("missing_keys", "unexpected_keys", "mismatched_keys") and v}
        if problems:
            raise CheckpointError(f"{os.fspath(path)!r} does not fit PromptDA {self.variant}: "
                                  + "; ".join(f"{k}: {sorted(v)[:3]}" for k, v in problems.items())
                                  + "; pass the weights of this variant (or its config=)")
        return net

    def _check_config(self, expected: Any) -> None:
        """Warn when the loaded network's architecture differs from the one dmzoo rebuilds from checkpoints."""
        loaded = self.net.config
        differ = [f for f in ARCHITECTURE_FIELDS if _listed(getattr(loaded, f)) != _listed(getattr(expected, f))]
        differ += [f"backbone.{f}" for f in BACKBONE_FIELDS
                   if _listed(getattr(loaded.backbone_config, f)) != _listed(getattr(expected.backbone_config, f))]
        if differ:
            warnings.warn(f"the loaded PromptDA {self.variant} differs from dmzoo's {self.variant} architecture in "
                          f"{', '.join(differ)}; a dmzoo checkpoint of it rebuilds with dmzoo's unless "
                          "model_kwargs carry config=model.net.config.to_dict()", stacklevel=3)

    def network_size(self, height: int, width: int) -> tuple[int, int]:
        """The (H, W) the network sees for an input of ``height`` x ``width`` pixels (multiples of 14).

        Plain ints even while a graph is recorded (a traced size is a tensor): the grid of an
        exported graph is the export's (see the module doc).
        """
        height, width = int(height), int(width)
        scale_h = scale_w = 1.0
        if self.image_size is not None:
            scale_h, scale_w = self.image_size[0] / height, self.image_size[1] / width
            if abs(1 - scale_w) < abs(1 - scale_h):
                scale_h = scale_w
            else:
                scale_w = scale_h
        return multiple_of_patch(scale_h * height), multiple_of_patch(scale_w * width)

    def prepare(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(pixel_values, prompt_depth)`` for transformers' forward, from normalised RGB and metres."""
        pixel_values = F.interpolate(rgb, size=self.network_size(rgb.shape[-2], rgb.shape[-1]), mode="bicubic",
                                     align_corners=False, antialias=True)
        flat = depth.flatten(1)
        constant = (flat.amax(dim=1) == flat.amin(dim=1)).to(depth.dtype).view(-1, 1, 1, 1)
        corner = torch.zeros_like(depth)
        corner[:, :, 0, 0] = 1e-6
        return pixel_values, depth + constant * corner

    def forward_normalized(self, rgb: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        pixel_values, prompt = self.prepare(rgb, depth)
        metres = self.net(pixel_values=pixel_values, prompt_depth=prompt).predicted_depth[:, None]
        metres = F.interpolate(metres, size=rgb.shape[-2:], mode="bicubic", align_corners=False)
        return metres.clamp_min(self.min_depth).log()

    def parameter_groups(self) -> list[dict[str, object]]:
        """The DINOv2 encoder at scale 1, the DPT decoder with its prompt fusion at ``decoder_lr_scale``."""
        encoder = list(self.net.backbone.parameters())
        ids = {id(p) for p in encoder}
        decoder = [p for p in self.parameters() if id(p) not in ids]
        return [{"name": "encoder", "params": encoder, "lr_scale": 1.0},
                {"name": "decoder", "params": decoder, "lr_scale": self.decoder_lr_scale}]


def _listed(value: Any) -> Any:
    return list(value) if isinstance(value, (list, tuple)) else value


def _builder(variant: str):
    def build(pretrained: bool | str | os.PathLike = False, **overrides: Any) -> PromptDA:
        return PromptDA(variant=variant, pretrained=pretrained, **overrides)

    build.__name__ = f"prompt_da_{variant}"
    build.__doc__ = f"Prompt Depth Anything with a {variant.upper()} encoder ({PromptDA.__doc__.splitlines()[0]})"
    return build


for _variant in VARIANTS:
    register_model(f"prompt_da_{_variant}")(_builder(_variant))
    register_hub_tag(HubTag(f"prompt_da_{_variant}", "hf", HUB_IDS[_variant], "Apache-2.0",
                            "the PromptDA authors' data: synthetic scenes with simulated LiDAR, "
                            "ARKitScenes and ScanNet++"))
