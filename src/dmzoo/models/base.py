"""The shared front of every dmzoo network: input checks (once, here) and input normalisation.

``DepthCompletionModel`` is the old name of :class:`DepthCompletionNet` (importable, with a
``DeprecationWarning``).
"""
from __future__ import annotations

import warnings

import torch
from torch import nn

from dmzoo.deprecation import renamed
from dmzoo.ops import completed_depth, in_graph

#: ImageNet statistics for RGB in [0, 1].
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
#: Matterport3D raw-depth statistics in metres, from the authors' code (docs/design.md, "Paper concepts").
MATTERPORT_DEPTH_MEAN = 2.1489
MATTERPORT_DEPTH_STD = 1.4279
#: Float RGB beyond [1 - this, this] draws a warning: it is probably 0-255 rather than [0, 1].
RGB_WARN_MAX = 1.5


class DepthCompletionNet(nn.Module):
    """Base class: checks ``(rgb, depth, mask)`` and normalises them the way the paper's code does.

    Subclasses implement :meth:`forward_normalized`. ``forward`` takes RGB in [0, 1]
    (N x 3 x H x W) and raw sensor depth in metres (N x 1 x H x W, 0 = missing) and returns log
    depth (natural log of metres), N x 1 x H x W. The mask of valid sensor pixels is
    ``depth > 0`` unless given.

    Input dtypes: uint8 RGB (what ``torchvision.io.read_image`` returns) is divided by 255;
    float64 and half inputs are computed in the model's dtype (float32 unless the model was
    converted). Integer depth, other integer RGB and NaN in RGB or the mask are refused, and
    float RGB far outside [0, 1] (0-255 values) gives a warning.

    Args:
        rgb_mean, rgb_std: per-channel statistics applied to RGB in [0, 1].
        depth_mean, depth_std: statistics (metres) that standardise valid depth; zeros stay zero.
    """

    #: Why an exported graph (ONNX, TorchScript) of this network serves only the export's example
    #: size; empty: one graph serves every size (:mod:`dmzoo.export`).
    fixed_export_size: str = ""
    #: The longer side that a traced example (TorchScript) needs at least, for a trace that serves
    #: every size: below it two maps the network resizes between have one size, and the trace
    #: keeps no resize between them (1: any size traces).
    min_trace_side: int = 1

    def __init__(self, rgb_mean: tuple[float, float, float] = IMAGENET_MEAN,
                 rgb_std: tuple[float, float, float] = IMAGENET_STD,
                 depth_mean: float = MATTERPORT_DEPTH_MEAN,
                 depth_std: float = MATTERPORT_DEPTH_STD) -> None:
        super().__init__()
        self.register_buffer("rgb_mean", torch.tensor(rgb_mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("rgb_std", torch.tensor(rgb_std).view(1, 3, 1, 1), persistent=False)
        self.depth_mean = float(depth_mean)
        self.depth_std = float(depth_std)

    @staticmethod
    def check_inputs(rgb: torch.Tensor, depth: torch.Tensor,
                     mask: torch.Tensor | None = None) -> None:
        """Raise ``ValueError`` saying what was expected when the inputs do not fit."""
        if rgb.ndim != 4 or rgb.shape[1] != 3:
            raise ValueError(f"rgb must be N x 3 x H x W (RGB in [0, 1]), got shape {tuple(rgb.shape)}; "
                             "add a batch axis with rgb[None] or move channels first with "
                             "rgb.permute(0, 3, 1, 2)")
        if depth.ndim != 4 or depth.shape[1] != 1:
            raise ValueError(f"depth must be N x 1 x H x W (metres, 0 = missing), got shape "
                             f"{tuple(depth.shape)}; add the channel axis with depth[:, None]")
        if rgb.shape[0] != depth.shape[0]:
            raise ValueError(f"batch mismatch: rgb has {rgb.shape[0]} images, depth has {depth.shape[0]}")
        if rgb.shape[-2:] != depth.shape[-2:]:
            raise ValueError(f"size mismatch: rgb is {tuple(rgb.shape[-2:])} (H, W), depth is "
                             f"{tuple(depth.shape[-2:])}; resize the depth with nearest-neighbour "
                             "interpolation to the RGB size first")
        if mask is not None and mask.shape != depth.shape:
            raise ValueError(f"mask must have the depth's shape {tuple(depth.shape)}, got {tuple(mask.shape)}")
        if not depth.is_floating_point():
            raise ValueError(f"depth must be float metres, got {depth.dtype}; integer depth is in sensor "
                             "units: divide by the units per metre first, e.g. depth.float() / 1000 for "
                             "millimetres")
        if rgb.dtype != torch.uint8 and not rgb.is_floating_point():
            raise ValueError(f"rgb must be float in [0, 1] or uint8 in [0, 255], got {rgb.dtype}; "
                             "convert with rgb.float() / rgb_max")
        if not torch.isfinite(depth).all():
            bad = int((~torch.isfinite(depth)).sum())
            raise ValueError(f"depth has {bad} non-finite values (NaN or inf); mark missing "
                             "readings with 0 instead, e.g. torch.nan_to_num(depth, nan=0.0, posinf=0.0)")
        for name, values in (("rgb", rgb), ("mask", mask)):
            if values is not None and values.is_floating_point() and not torch.isfinite(values).all():
                bad = int((~torch.isfinite(values)).sum())
                raise ValueError(f"{name} has {bad} non-finite values (NaN or inf); replace them, e.g. "
                                 f"torch.nan_to_num({name}, nan=0.0)")
        if rgb.is_floating_point() and rgb.numel() and (rgb.amax() > RGB_WARN_MAX or rgb.amin() < 1.0 - RGB_WARN_MAX):
            warnings.warn(f"rgb spans [{float(rgb.amin()):.4g}, {float(rgb.amax()):.4g}] but the model expects "
                          "RGB in [0, 1]; divide 0-255 values by 255 (or pass uint8)", stacklevel=3)

    def _as_model_dtype(self, rgb: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor | None
                        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """RGB in [0, 1], depth and the mask (``depth > 0`` if None) in the model's float dtype."""
        dtype = self.rgb_mean.dtype
        rgb = rgb.to(dtype) / 255.0 if rgb.dtype == torch.uint8 else rgb.to(dtype)
        depth = depth.to(dtype)
        mask = (depth > 0).to(dtype) if mask is None else mask.to(dtype)
        return rgb, depth, mask

    def normalize(self, rgb: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor]:
        """ImageNet-normalise RGB; standardise depth where the mask is set, zero elsewhere."""
        rgb = (rgb - self.rgb_mean.to(rgb.dtype)) / self.rgb_std.to(rgb.dtype)
        depth = torch.where(mask > 0, (depth - self.depth_mean) / self.depth_std,
                            torch.zeros_like(depth))
        return rgb, depth

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor,
                mask: torch.Tensor | None = None) -> torch.Tensor:
        """Return log depth (N x 1 x H x W) from RGB in [0, 1] and sensor depth in metres."""
        if not in_graph():
            self.check_inputs(rgb, depth, mask)
        rgb, depth, mask = self._as_model_dtype(rgb, depth, mask)
        rgb_n, depth_n = self.normalize(rgb, depth, mask)
        return self.forward_normalized(rgb_n, depth_n, mask)

    def forward_normalized(self, rgb: torch.Tensor, depth: torch.Tensor,
                           mask: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def parameter_groups(self) -> list[dict[str, object]]:
        """The optimiser's parameter groups: ``[{"name", "params", "lr_scale"}, ...]``.

        ``DepthCompletionSystem`` gives each group ``lr * lr_scale``. One group at scale 1 by
        default; a network whose parts train at different rates (a pretrained encoder and a new
        head) returns one group per part.
        """
        return [{"name": "all", "params": list(self.parameters()), "lr_scale": 1.0}]

    def forward_gflop(self, size: tuple[int, int] = (256, 320)) -> float:
        """Forward GFLOP of one image of ``size`` (H, W) in eval mode, by ``torch.utils.flop_counter``."""
        from torch.utils.flop_counter import FlopCounterMode

        was_training = self.training
        rgb = torch.rand(1, 3, *size, device=self.rgb_mean.device)
        depth = torch.rand(1, 1, *size, device=self.rgb_mean.device) * 4
        try:
            with FlopCounterMode(display=False) as counter, torch.no_grad():
                self.eval()(rgb, depth)
        finally:
            self.train(was_training)
        return counter.get_total_flops() / 1e9

    @torch.no_grad()
    def predict(self, rgb: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor | None = None,
                align_median: bool = False) -> torch.Tensor:
        """Completed depth in metres (N x 1 x H x W).

        With ``align_median``, each image's log prediction is shifted so that its median over the
        valid sensor pixels equals that of the sensor (no ground truth is used). This pins the
        global scale that the pairwise losses leave free.
        """
        return completed_depth(self(rgb, depth, mask), depth, align_median)


# The old name, still importable with a DeprecationWarning.
__getattr__ = renamed(__name__, globals(), {"DepthCompletionModel": "DepthCompletionNet"})
