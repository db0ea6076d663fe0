"""Export a trained dmzoo model to ONNX or TorchScript, with dynamic image height and width.

The exported graph takes ``rgb`` (N, 3, H, W) float32 in [0, 1] and ``depth`` (N, 1, H, W)
float32 sensor depth in metres (0 = missing) and returns ``depth`` (N, 1, H, W): completed depth
in metres (or log depth with ``output="log_depth"``). The valid-pixel mask is derived inside the
graph as ``depth > 0``. DM-LRN is pure PyTorch (no custom CUDA kernels), so both exporters
take the network's own ``forward`` as is; its input checks (which raise on bad shapes or NaN) are
skipped while tracing or exporting, so clean the inputs before feeding a deployed model.

A network whose ``fixed_export_size`` names a reason (PromptDA) exports at the example size
only: the ONNX file has static shapes (batch 1, the example's H x W), and a warning says so.
Any other export serves every size, and is checked for it before it is written: an example size
too small for the graph to record the network's resizes (below ``min_trace_side``) is refused,
and the file is compared with the network at a second size.
"""
from __future__ import annotations

import copy
import importlib.util
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import torch
from torch import nn

from dmzoo.atomic import atomic_paths, write_atomically
from dmzoo.models.base import DepthCompletionNet
from dmzoo.ops import completed_depth
from dmzoo.reference import ModelLike, load_network, parse_reference

__all__ = ["ExportableDepthModel", "as_exportable", "export_model", "export_onnx", "export_torchscript",
           "load_for_export"]

ExportFormat = Literal["onnx", "torchscript"]
#: The oldest ONNX opset the TorchDynamo exporter writes; it silently writes 18 when asked for less.
MIN_OPSET = 18
FORMATS: tuple[str, ...] = ("onnx", "torchscript")
#: An export for every size is checked at its example size plus this on each side.
SECOND_SIZE_STEP = 33
#: ONNX output name per ``output`` choice (an input is already called ``depth``).
OUTPUT_NAMES = {"depth": "completed_depth", "log_depth": "log_depth"}
#: What the exporters take: a model reference (:mod:`dmzoo.reference`; not a graph) or a wrapper.
Exportable = ModelLike | nn.Module


class ExportableDepthModel(nn.Module):
    """``(rgb, depth) -> depth`` in metres: a zoo network's ``forward``, plus the median shift, for export.

    Args:
        model: a :class:`~dmzoo.models.base.DepthCompletionNet` (e.g. ``DepthCompletionSystem.model``).
        output: ``"depth"`` (metres, ``exp`` of the network output) or ``"log_depth"``.
        align_median: shift each log prediction so its median over the valid sensor pixels matches
            the sensor's (as ``DepthCompletionSystem(align_median=True)`` does at inference).
    """

    def __init__(self, model: DepthCompletionNet, output: Literal["depth", "log_depth"] = "depth",
                 align_median: bool = False) -> None:
        super().__init__()
        if not isinstance(model, DepthCompletionNet):
            raise ValueError(f"export needs a dmzoo DepthCompletionNet, got {type(model).__name__}; pass "
                             "dmzoo.create_model(name), a DepthCompletionSystem, a checkpoint or a pretrained tag")
        if output not in ("depth", "log_depth"):
            raise ValueError(f"output must be 'depth' or 'log_depth', got {output!r}")
        self.model, self.output, self.align_median = model, output, bool(align_median)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        # The mask is depth > 0; the network's checks are skipped in a graph.
        return completed_depth(self.model(rgb, depth), depth, self.align_median, self.output)


def load_for_export(reference: ModelLike, output: Literal["depth", "log_depth"] = "depth") -> ExportableDepthModel:
    """The model of any reference but a graph (a name, a tag, a checkpoint, a system, a network),
    wrapped for export in eval mode (:func:`as_exportable`); what :func:`export_model` exports."""
    return as_exportable(reference, output)


def as_exportable(model: Exportable, output: Literal["depth", "log_depth"] | None = None) -> ExportableDepthModel:
    """``model`` wrapped for export, in eval mode: an ``ExportableDepthModel`` as it is, or a model
    reference (:func:`dmzoo.reference.load_network`; an exported graph is refused).

    A ``DepthCompletionSystem`` (or its checkpoint, or a tag) keeps its ``align_median`` setting; a
    bare network is exported without the median shift. ``output`` defaults to ``"depth"``, or to
    the wrapper's own for an ``ExportableDepthModel``.
    """
    if isinstance(model, ExportableDepthModel):
        if output is not None and output != model.output:
            raise ValueError(f"the ExportableDepthModel was built with output={model.output!r}, not {output!r}; "
                             "build it with the output you want, or pass its .model")
        return model.eval()
    network, aligned = load_network(parse_reference(model).require_torch("export"))
    return ExportableDepthModel(network, output or "depth", aligned).eval()


def _example_inputs(height: int, width: int, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Synthetic rgb in [0, 1] and depth 0.5..4.5 m with 30 % holes: the trace follows real paths."""
    _check_positive((height, width))
    generator = torch.Generator().manual_seed(0)
    rgb = torch.rand(batch, 3, height, width, generator=generator)
    depth = 0.5 + 4.0 * torch.rand(batch, 1, height, width, generator=generator)
    depth = depth * (torch.rand(batch, 1, height, width, generator=generator) > 0.3)
    return rgb, depth


def _check_positive(example_size: tuple[int, int]) -> None:
    """Raise ValueError for an example size with a side under 1 pixel."""
    if min(example_size) < 1:
        raise ValueError(f"example size must be positive (height, width), got {tuple(example_size)}")


def _fixed_size(model: ExportableDepthModel, example_size: tuple[int, int], format: str) -> bool:
    """Warn and return True when ``model``'s network exports at the example size only."""
    reason = model.model.fixed_export_size
    if reason:
        height, width = example_size
        warnings.warn(f"{type(model.model).__name__} exports at a fixed input size ({reason}): the {format} file "
                      f"takes 1 x 3 x {height} x {width} RGB and 1 x 1 x {height} x {width} depth; export again "
                      "with another example size (dmzoo export --height H --width W) for other inputs",
                      stacklevel=3)
    return bool(reason)


def export_onnx(model: Exportable, path: str | os.PathLike, example_size: tuple[int, int] = (256, 320),
                opset: int = 18, dynamic: bool | None = None, optimize: bool = True,
                output: Literal["depth", "log_depth"] | None = None) -> Path:
    """Write ``model`` as ONNX (inputs ``rgb``, ``depth``; output ``depth``) and check it with onnx.

    ``model`` is anything :func:`as_exportable` takes (a model reference but a graph, or a wrapper).

    With ``dynamic`` the batch, height and width axes are symbolic, so one file serves any image
    size; the example size only drives the export. ``None`` (default): dynamic unless the
    network's ``fixed_export_size`` names a reason, in which case the file has the example's
    static shapes (``dynamic=True`` is then an error naming it). ``optimize`` runs onnxscript's graph
    optimiser (constant folding, fusion): slower to export, same outputs. Uses the TorchDynamo exporter (needs
    ``onnxscript``: ``pip install dmzoo[onnx]``).

    A dynamic export records Python branches on sizes as taken at the example: an example whose
    longer side is below the network's ``min_trace_side`` is refused (ValueError), and where ONNX
    Runtime is installed (``dmzoo[onnx]`` installs it) the graph is checked against the network
    at a second size, batch 2, within 1e-4 relative, before it is written.
    """
    try:
        import onnx
    except ImportError as error:
        raise ImportError("ONNX export needs onnx and onnxscript: pip install 'dmzoo[onnx]'") from error
    newest = onnx.defs.onnx_opset_version()
    if not MIN_OPSET <= opset <= newest:
        raise ValueError(f"ONNX opset {opset} is not supported: dmzoo exports opsets {MIN_OPSET} to {newest} "
                         f"(the installed onnx); pass --opset {MIN_OPSET} or later")
    model = as_exportable(model, output)
    reason = model.model.fixed_export_size
    if dynamic and reason:
        raise ValueError(f"{type(model.model).__name__} cannot be exported with dynamic sizes: {reason}. Export it "
                         "at the size you will feed it with dynamic=False (what dynamic=None and dmzoo export "
                         "do), e.g. export_onnx(model, path, example_size=(H, W), dynamic=False)")
    if dynamic is None:
        dynamic = not _fixed_size(model, example_size, "ONNX")
    if dynamic:
        _refuse_small_example(model, example_size, "ONNX")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Traced from batch 2 and standard-layout weights: from batch 1 or channels-last weights (a
    # checkpoint trained on dmzoo's fast path) the exporter fixes the batch of some resize sizes
    # at 1, and the graph then fails on larger batches.
    model = copy.deepcopy(model).to(memory_format=torch.contiguous_format)
    rgb, depth = _example_inputs(*example_size, batch=2 if dynamic else 1)
    shapes = None
    if dynamic:
        # DYNAMIC rather than named Dims: the exporter then derives the size relations itself
        # instead of failing on (or slowly proving) constraints of the "same"-padding arithmetic.
        size = torch.export.Dim.DYNAMIC
        shapes = {"rgb": {0: size, 2: size, 3: size}, "depth": {0: size, 2: size, 3: size}}
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporter's progress chatter
        program = torch.onnx.export(model, (rgb, depth), input_names=["rgb", "depth"],
                                    output_names=[OUTPUT_NAMES[model.output]], opset_version=opset,
                                    dynamic_shapes=shapes, dynamo=True, optimize=optimize,
                                    verbose=False)
    with atomic_paths(path) as (temporary,):  # renamed once checked: no half-written model
        program.save(os.fspath(temporary))
        onnx.checker.check_model(os.fspath(temporary))
        written = max((entry.version for entry in onnx.load(os.fspath(temporary), load_external_data=False)
                       .opset_import if entry.domain in ("", "ai.onnx")), default=None)
        if written != opset:
            raise ValueError(f"the exporter wrote ONNX opset {written} instead of the requested {opset}; "
                             f"nothing was written to {path}: pass --opset {written}")
        if dynamic and importlib.util.find_spec("onnxruntime") is not None:
            _check_second_size(_onnxruntime_runner(temporary), model, example_size, "ONNX", path, rtol=1e-4, atol=1e-5)
    return path


def _onnxruntime_runner(path: Path) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """``run(rgb, depth)`` of an exported file under ONNX Runtime's CPU provider."""
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.log_severity_level = 4  # a failure is reported by the check, not logged twice
    session = onnxruntime.InferenceSession(os.fspath(path), options, providers=["CPUExecutionProvider"])
    return lambda rgb, depth: torch.from_numpy(session.run(None, {"rgb": rgb.numpy(), "depth": depth.numpy()})[0])


def export_torchscript(model: Exportable, path: str | os.PathLike, example_size: tuple[int, int] = (256, 320),
                       output: Literal["depth", "log_depth"] | None = None) -> Path:
    """Write ``model`` as a traced TorchScript file, loadable with ``torch.jit.load`` without dmzoo.

    ``model`` is anything :func:`as_exportable` takes (a model reference but a graph, or a wrapper).

    Tracing records tensor-shape arithmetic symbolically, so the file also runs at sizes other
    than the example one, except for a network whose ``fixed_export_size`` names a reason (a
    warning says so). It records Python branches on sizes as taken at the example, though: an
    example whose longer side is below the network's ``min_trace_side`` is refused, and the trace
    is checked against the network at a second size, within 1e-5 relative, before it is written.

    Raises:
        ValueError: the example size cannot serve other sizes, or the trace differs from the
            network at the second size; nothing is written.
    """
    model = as_exportable(model, output)
    fixed = _fixed_size(model, example_size, "TorchScript")
    if not fixed:
        _refuse_small_example(model, example_size, "TorchScript")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        traced = torch.jit.trace(model, _example_inputs(*example_size), check_trace=False)
    if not fixed:
        _check_second_size(traced, model, example_size, "TorchScript", path, rtol=1e-5, atol=1e-6)
    return write_atomically(path, lambda handle: torch.jit.save(traced, handle))


def _check_second_size(run: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], model: ExportableDepthModel,
                       example_size: tuple[int, int], format: str, path: Path, rtol: float, atol: float) -> None:
    """Raise ValueError unless ``run`` (the exported file) computes ``model`` at a second size.

    The second size is the example's plus :data:`SECOND_SIZE_STEP` on each side (one stride-32
    cell more, of the other parity), at batch 2; ``path``, then not written, is named.
    """
    height, width = example_size
    size = (height + SECOND_SIZE_STEP, width + SECOND_SIZE_STEP)
    rgb, depth = _example_inputs(*size, batch=2)
    with torch.no_grad():
        expected = model(rgb, depth)
        try:
            got = run(rgb, depth)
        except Exception as error:  # TorchScript's and ONNX Runtime's errors share no type
            lines = str(error).strip().splitlines()
            why = f"fails there ({type(error).__name__}: {lines[-1] if lines else ''})"
        else:
            if got.shape == expected.shape and torch.allclose(got, expected, rtol=rtol, atol=atol):
                return
            why = (f"gives other values there (largest difference {float((got - expected).abs().max()):.2g})"
                   if got.shape == expected.shape else f"gives shape {tuple(got.shape)} there")
    raise ValueError(f"the {format} export of {type(model.model).__name__} at {height}x{width} does not serve "
                     f"{size[0]}x{size[1]}: it {why}; nothing was written to {path}: export at a larger example size")


def _refuse_small_example(model: ExportableDepthModel, example_size: tuple[int, int], format: str) -> None:
    """Raise ValueError for an example size whose recorded graph cannot serve other sizes (``min_trace_side``)."""
    _check_positive(example_size)
    side = model.model.min_trace_side
    if max(example_size) < side:
        height, width = example_size
        raise ValueError(f"a {format} export of {type(model.model).__name__} at {height}x{width} would be wrong at "
                         f"every other size (below a side of {side} two of its maps that it resizes between have one "
                         f"size, and the graph keeps no resize there); export at a size with a side of at least "
                         f"{side}, the smallest being 1x{side} (dmzoo export --height {height} --width {side})")


def export_model(reference: ModelLike, path: str | os.PathLike, format: ExportFormat = "onnx",
                 example_size: tuple[int, int] = (256, 320), output: Literal["depth", "log_depth"] = "depth",
                 opset: int = 18) -> Path:
    """Load a model reference (a checkpoint, a tag, a name, a system, a network; not a graph) and
    export it (what ``dmzoo export`` runs); returns the written file."""
    if format not in FORMATS:
        raise ValueError(f"export format must be one of {', '.join(FORMATS)}, got {format!r}")
    model = load_for_export(reference, output)
    if format == "onnx":
        return export_onnx(model, path, example_size, opset=opset)
    return export_torchscript(model, path, example_size)
