"""The shared front of the paper's comparison models: official inputs in, official outputs out.

A comparison model is the published network of another paper, computing exactly the function of
its official code (checked against outputs of that code, ``tests/test_comparison_models.py``).
:class:`ComparisonNet` puts it behind dmzoo's interface:

- RGB in [0, 1] and sensor depth in metres (0 = missing) in, at any H x W: the inputs are padded
  on the bottom and right to the network's :attr:`~ComparisonNet.multiple` (RGB and keyword
  inputs by edge replication, depth with 0 = missing) and every output is cropped back.
- :meth:`~ComparisonNet.outputs` returns every official output in metres, under the official
  names, as the official code returns them (confidences, multi-scale predictions, guidance
  maps): what the official losses train on.
- ``forward`` returns the log of the main output, clamped below at ``min_depth`` metres (and,
  where ``max_depth`` is set, above at it, as the KITTI test code of Van Gansbeke et al. clamps
  at 85 m): random or early weights can predict depth at or below 0 m, whose log does not exist. The clamp passes
  the gradient straight through (the gradient of ``log(max(d, min_depth))`` is taken as if the
  clamp were not there, scaled by ``1 / max(d, min_depth)``), so that a log-space loss still
  pushes a prediction below the clamp upwards instead of leaving it without gradient.
"""
from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor
from torch.nn import functional as F

from dmzoo.models.hub import ForeignDepthNet
from dmzoo.ops import in_graph

__all__ = ["DEFAULT_MIN_DEPTH", "ComparisonNet", "straight_through_clamp"]

#: Metres: the main output is clamped below at this before its log (see the module docstring).
DEFAULT_MIN_DEPTH = 1e-3


def straight_through_clamp(depth: Tensor, min_depth: float, max_depth: float | None = None) -> Tensor:
    """``depth`` clamped to ``[min_depth, max_depth]``, with the gradient of the identity.

    The value is the clamp's exactly (``depth - depth.detach()`` is 0 in any float format), so a
    far negative bf16 prediction cannot cancel to 0 m on its way through the clamp.
    """
    return depth.clamp(min_depth, max_depth).detach() + (depth - depth.detach())


class ComparisonNet(ForeignDepthNet):
    """Base class of a comparison model: pads, calls :meth:`official`, crops, clamps, logs.

    Subclasses set the class attributes and implement :meth:`official`, which receives padded
    RGB in [0, 1], depth in metres (0 = missing), the mask (``depth > 0`` unless given) and the
    keyword inputs named in :attr:`extra_inputs`, and returns the official outputs by name.

    Args:
        min_depth: metres; the main output is clamped below at it before its log.
        max_depth: metres; where set, the main output is clamped above at it too (None: no cap).
    """

    #: The paper, as the model table cites it.
    paper: str = ""
    #: Licence of the official code (the port is dmzoo's own code, under dmzoo's licence).
    code_licence: str = ""
    #: Licence of the released weights.
    weights_licence: str = ""
    #: Height and width must be multiples of this for the official network.
    multiple: int = 1
    #: The official output used at test (the one ``forward`` returns the log of).
    main_output: str = ""
    #: One line on what the network is, for the model table.
    summary: str = ""
    #: The parameter count of the official network (the port's must equal it).
    official_parameters: int = 0
    #: The official repository and commit whose function this port computes.
    official_code: str = ""
    #: The registered name of the official training loss (a run with it is an "official" run).
    official_loss: str = ""
    #: The pretrained start of the official training, if any (e.g. Cityscapes ERFNet weights) and
    #: where its choice is documented, for the protocol card.
    start_name: str = "pretrained weights"
    start_source: str = "the official code starts from random weights"
    #: Keyword inputs the network takes besides RGB and depth (``normals``, ``boundary``), each
    #: N x C x H x W; a DataModule that provides them puts them in the batch under these names.
    extra_inputs: tuple[str, ...] = ()

    def __init__(self, min_depth: float = DEFAULT_MIN_DEPTH, max_depth: float | None = None) -> None:
        super().__init__()
        if not min_depth > 0:
            raise ValueError(f"min_depth must be > 0 metres (the log of the clamped output), got {min_depth}")
        if max_depth is not None and not max_depth > min_depth:
            raise ValueError(f"max_depth must exceed min_depth ({min_depth} m), got {max_depth}; "
                             "None leaves the output uncapped")
        self.min_depth = float(min_depth)
        self.max_depth = None if max_depth is None else float(max_depth)

    def normalize(self, rgb: Tensor, depth: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
        """RGB stays in [0, 1] and depth in metres (0 where the mask is not set): the official
        networks apply their own input conventions inside :meth:`official`."""
        return rgb, depth * (mask > 0).to(depth.dtype)

    def check_extra_inputs(self, extra: Mapping[str, Tensor | None], rgb: Tensor) -> None:
        """Refuse keyword inputs the network does not take, or of the wrong size."""
        unknown = sorted(set(extra) - set(self.extra_inputs))
        if unknown:
            takes = ", ".join(self.extra_inputs) or "none"
            raise TypeError(f"{type(self).__name__} got unknown keyword inputs {unknown}; it takes: {takes}")
        for name, value in extra.items():
            if value is None:
                continue
            if not isinstance(value, Tensor) or value.ndim != 4 or value.shape[0] != rgb.shape[0] \
                    or value.shape[-2:] != rgb.shape[-2:]:
                shape = tuple(value.shape) if isinstance(value, Tensor) else type(value).__name__
                raise ValueError(f"{name} must be N x C x H x W with the RGB's N, H and W "
                                 f"({rgb.shape[0]}, {rgb.shape[-2]}, {rgb.shape[-1]}), got {shape}")
            if not value.is_floating_point() or not torch.isfinite(value).all():
                raise ValueError(f"{name} must be finite floats, got {value.dtype}"
                                 + ("" if not value.is_floating_point() else " with NaN or inf values"))

    def outputs(self, rgb: Tensor, depth: Tensor, mask: Tensor | None = None,
                **extra: Tensor | None) -> dict[str, Tensor]:
        """Every official output (metres, official names), at the input's H x W."""
        if not in_graph():
            self.check_inputs(rgb, depth, mask)
            self.check_extra_inputs(extra, rgb)
        rgb, depth, mask = self._as_model_dtype(rgb, depth, mask)
        rgb, depth = self.normalize(rgb, depth, mask)
        height, width = rgb.shape[-2:]
        pad = (0, -width % self.multiple, 0, -height % self.multiple)
        extra = {k: v.to(rgb.dtype) for k, v in extra.items() if v is not None}
        # Padded unconditionally (by 0 pixels where the size fits): a traced or exported graph then
        # keeps the padding, and serves sizes that need it even when the example size did not.
        rgb = F.pad(rgb, pad, mode="replicate")
        depth, mask = F.pad(depth, pad), F.pad(mask, pad)
        extra = {k: F.pad(v, pad, mode="replicate") for k, v in extra.items()}
        out = self.official(rgb, depth, mask, **extra)
        return {name: value[..., :height, :width] for name, value in out.items()}

    def log_depth(self, outputs: Mapping[str, Tensor]) -> Tensor:
        """Log of the main output (metres), clamped to ``[min_depth, max_depth]`` (straight-through
        gradient), in at least float32 (a bf16 log of 1 mm would round)."""
        depth = outputs[self.main_output]
        depth = depth.to(torch.promote_types(depth.dtype, torch.float32))
        return straight_through_clamp(depth, self.min_depth, self.max_depth).log()

    def forward(self, rgb: Tensor, depth: Tensor, mask: Tensor | None = None,
                **extra: Tensor | None) -> Tensor:
        """Log depth (N x 1 x H x W) of the main official output."""
        return self.log_depth(self.outputs(rgb, depth, mask, **extra))

    def official(self, rgb: Tensor, depth: Tensor, mask: Tensor, **extra: Tensor) -> dict[str, Tensor]:
        """The official network on padded inputs: RGB [0, 1], depth in metres, the mask."""
        raise NotImplementedError
