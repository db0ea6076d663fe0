"""Inference runtimes: PyTorch, or the exported ONNX graph under ONNX Runtime or OpenVINO.

All runtimes compute the same function (within 1e-4 relative of PyTorch fp32; the tests check
each installed one at odd sizes and at batch 1 and 2). :class:`CompletionSession` holds one loaded
model on one runtime for frame-by-frame use; ``dmzoo.complete(..., runtime=...)`` and
``dmzoo predict --runtime`` use it.

``auto`` (the default) runs the exported graph under the first installed runtime of
:data:`AUTO_ORDER` (the fastest frame by frame on a CPU, as ``benchmarks/inference.py`` measures it) when the
model comes from a checkpoint file on the CPU, and PyTorch otherwise: on a GPU, for an in-memory
network (which has no file to cache its export beside), and for networks whose graph does not
serve every input size (:class:`~dmzoo.models.hub.ForeignDepthNet`: PromptDA exports at one
size). The environment variable ``DMZOO_RUNTIME`` replaces ``auto`` as the default.

The export (30 to 60 s per model on a 2-core CPU) is paid once: the ONNX graph is cached in
``.dmzoo-cache/`` beside the checkpoint (or in ``$XDG_CACHE_HOME/dmzoo`` where that folder is not
writable, and for in-memory networks), named by the SHA-256 of the checkpoint file (of the
weights, for a network), the median alignment, dmzoo's :data:`GRAPH_REVISION` and the torch
version that exported it. Each runtime's own form of the graph (ONNX Runtime's optimised graph,
OpenVINO's IR) is cached next to it under the runtime's version, so an upgrade of dmzoo, torch
or the runtime re-derives it and never reads a stale one. Every cached file is written under a
temporary name of its own and renamed into place (:func:`dmzoo.atomic.atomic_paths`), so
processes that export one checkpoint at once never share a temporary, and a failure leaves no
file behind. The graph for ordinary sizes (:func:`ordinary_graph`) is checked against the general
one when it is derived and, in a session, at each batch shape it serves; where it differs, a
warning (the ``dmzoo.runtimes`` logger) says so and the general graph serves.
"""
from __future__ import annotations

import copy
import hashlib
import importlib.metadata
import importlib.util
import logging
import os
import tempfile
from collections.abc import Iterator
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from dmzoo.atomic import atomic_paths
from dmzoo.data.dataset import rgb_to_tensor
from dmzoo.data.io import PLAUSIBLE_DEPTH_M, UINT16_INVALID
from dmzoo.frames import checked_prediction, prepared_depth
from dmzoo.models.hub import ForeignDepthNet
from dmzoo.reference import ModelLike, load_network, parse_reference

__all__ = ["AUTO_ORDER", "GRAPH_REVISION", "RUNTIMES", "CompletionSession", "cached_onnx", "installed_runtimes",
           "quantize_int8", "resolve_runtime", "session_for"]

log = logging.getLogger(__name__)

Runtime = Literal["auto", "torch", "onnxruntime", "openvino"]
RUNTIMES: tuple[str, ...] = ("torch", "onnxruntime", "openvino")
#: ``auto``'s preference on a CPU, fastest first (``benchmarks/inference.py``; see docs/design.md).
AUTO_ORDER: tuple[str, ...] = ("onnxruntime", "openvino", "torch")
#: The pip extra that installs each exported runtime.
EXTRAS = {"onnxruntime": "onnx", "openvino": "openvino"}
#: The environment variable that replaces ``auto`` as the default runtime.
RUNTIME_ENV = "DMZOO_RUNTIME"
CACHE_FOLDER = ".dmzoo-cache"
#: The revision of the graphs dmzoo exports and derives, part of every cached file's name. Bump it
#: whenever the exported graph changes (the network's forward, the export, :func:`ordinary_graph`),
#: so that a cache written by an older dmzoo is never read. 2: the export traces at batch 2 from
#: standard-layout weights (the graphs before it, whose names carry no revision, fixed the batch
#: of some resizes at 1).
GRAPH_REVISION = 2
#: Image sizes whose sides are multiples of this, and at least ORDINARY_MIN, take the graph for
#: ordinary sizes (:func:`ordinary_graph`): DM-LRN's output stride, and 3 times it.
ORDINARY_MULTIPLE = 32
ORDINARY_MIN = 96
#: How close the graph for ordinary sizes must come to the general graph, relative.
ORDINARY_RTOL = 1e-5
#: Bytes read at a time while hashing a checkpoint.
HASH_CHUNK = 1 << 22


def _importable(name: str) -> bool:
    return importlib.util.find_spec(name) is not None


def installed_runtimes() -> tuple[str, ...]:
    """The runtimes this environment can run: torch, and each exported one whose packages import.

    An exported runtime also needs the exporter (``onnx``, ``onnxscript``: ``pip install 'dmzoo[onnx]'``).
    """
    exporter = _importable("onnx") and _importable("onnxscript")
    return ("torch", *(name for name in RUNTIMES[1:] if exporter and _importable(name)))


def runtime_version(runtime: str) -> str:
    """The installed version of ``runtime``'s package (torch's for ``torch``), as pip names it."""
    return importlib.metadata.version(runtime)


def resolve_runtime(runtime: str | None = None, from_file: bool = True, exportable: bool = True,
                    device: str | torch.device | None = None) -> str:
    """The runtime that ``runtime`` names (``None``: ``$DMZOO_RUNTIME``, else ``auto``), checked.

    Args:
        from_file: the model is a checkpoint or an exported file, so its export can be cached
            beside it; ``auto`` runs PyTorch for an in-memory network.
        exportable: the network exports to ONNX (not a foreign network).
        device: where the caller asked to run; the exported runtimes run on the CPU.

    Raises:
        ValueError: an unknown name, a runtime that is not installed (with the pip line), or an
            exported runtime for a network that does not export or on a GPU.
    """
    runtime = runtime or os.environ.get(RUNTIME_ENV) or "auto"
    if runtime not in ("auto", *RUNTIMES):
        source = f" (from ${RUNTIME_ENV})" if runtime == os.environ.get(RUNTIME_ENV) else ""
        raise ValueError(f"unknown runtime {runtime!r}{source}; choose auto, {', '.join(RUNTIMES)}")
    on_cpu = device is None or torch.device(device).type == "cpu"
    installed = installed_runtimes()
    if runtime == "auto":
        if not (from_file and exportable and on_cpu):
            return "torch"
        return next(name for name in AUTO_ORDER if name in installed)
    if runtime == "torch":
        return runtime
    if not exportable:
        raise ValueError(f"runtime {runtime!r} runs an exported ONNX graph of every input size, and this network "
                         "does not export to one (PromptDA exports at one fixed size: dmzoo export); "
                         "use runtime='torch'")
    if not on_cpu:
        raise ValueError(f"runtime {runtime!r} runs on the CPU; drop device={str(device)!r} or use runtime='torch'")
    if runtime not in installed:
        raise ValueError(f"runtime {runtime!r} is not installed: pip install 'dmzoo[onnx,{EXTRAS[runtime]}]'")
    return runtime


# ---------------------------------------------------------------------------------- the cache
def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes, hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(HASH_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def weights_sha256(network: nn.Module) -> str:
    """The SHA-256 of a network's class and state (names, shapes, dtypes and values), hex."""
    digest = hashlib.sha256(f"{type(network).__module__}.{type(network).__qualname__}".encode())
    for name, tensor in network.state_dict().items():
        tensor = tensor.detach().cpu().contiguous()
        digest.update(f"{name}{tuple(tensor.shape)}{tensor.dtype}".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def user_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/dmzoo`` (``~/.cache/dmzoo``): where exports go that have no writable folder."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "dmzoo"


def _writable_cache(beside: Path | None) -> Path:
    """``beside/.dmzoo-cache`` if it can be created and written, else the user cache."""
    if beside is not None:
        folder = beside / CACHE_FOLDER
        try:
            folder.mkdir(exist_ok=True)
            if os.access(folder, os.W_OK):
                return folder
        except OSError:
            pass
    folder = user_cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def cached_onnx(network: nn.Module, align_median: bool, checkpoint: str | os.PathLike | None = None,
                cache_dir: str | os.PathLike | None = None) -> Path:
    """The ONNX graph of ``network`` (completed depth in metres), exported on the first call only.

    Args:
        network: the zoo network (of ``checkpoint``, when given).
        align_median: whether the graph median-aligns its log prediction to the sensor.
        checkpoint: the file the network was loaded from: the key is its SHA-256 and the cache
            lies beside it. Without one the key is the weights' SHA-256, cached in the user cache.
        cache_dir: the folder to cache in instead.

    The key also holds :data:`GRAPH_REVISION` and torch's version. Processes that export one
    graph at once each write a temporary of their own and rename it into place
    (:func:`~dmzoo.atomic.atomic_paths`): the cache holds one complete graph either way.
    """
    from dmzoo.export import ExportableDepthModel, export_onnx

    if checkpoint is not None:
        stem, key = Path(checkpoint).stem, file_sha256(checkpoint)[:16]
    else:
        stem, key = type(network).__name__.lower(), weights_sha256(network)[:16]
    folder = Path(cache_dir) if cache_dir is not None else _writable_cache(
        Path(checkpoint).resolve().parent if checkpoint is not None else None)
    aligned = "aligned" if align_median else "raw"
    path = folder / f"{stem}-{key}-{aligned}-graph{GRAPH_REVISION}-torch{torch.__version__}.onnx"
    if not path.is_file():  # a float32 copy in eval mode: the caller's network is left as it was
        export_onnx(ExportableDepthModel(copy.deepcopy(network).float(), "depth", align_median).eval(), path)
    return path


def is_ordinary(height: int, width: int) -> bool:
    """Whether an image size takes the graph for ordinary sizes: both sides multiples of 32 and at least 96.

    At such sizes every stride-2 layer of the encoder sees an even size, so TensorFlow's "same"
    padding is the same for all of them, and every mask projection has the 3 x stride pixels of
    the authors' unpadded path (see :class:`~dmzoo.models.modulation.MaskProjection`).
    """
    return height % ORDINARY_MULTIPLE == 0 and width % ORDINARY_MULTIPLE == 0 and min(height, width) >= ORDINARY_MIN


def _tensor_values(model: Any, names: list[str], size: tuple[int, int]) -> list[np.ndarray]:
    """The values of the tensors ``names`` of an ONNX ``model`` for one input of ``size`` (H, W)."""
    import onnx
    import onnxruntime

    model = copy.deepcopy(model)
    types = {info.name: info.type.tensor_type.elem_type
             for info in onnx.shape_inference.infer_shapes(model).graph.value_info}
    model.graph.output.extend(onnx.helper.make_tensor_value_info(name, types.get(name, onnx.TensorProto.FLOAT), None)
                              for name in names)
    session = onnxruntime.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    generator = np.random.default_rng(0)
    rgb = generator.random((1, 3, *size), np.float32)
    depth = (0.5 + 4 * generator.random((1, 1, *size), np.float32)) * (generator.random((1, 1, *size)) > 0.3)
    return session.run(names, {"rgb": rgb, "depth": depth.astype(np.float32)})


def _relative_difference(got: np.ndarray, expected: np.ndarray) -> float:
    """The largest ``|got - expected| / |expected|`` (inf where the shapes differ)."""
    if got.shape != expected.shape:
        return float("inf")
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.abs(got - expected) / np.abs(expected)
    return float(np.where(np.isnan(ratio), 0, ratio).max())


def _same_outputs(got: np.ndarray, expected: np.ndarray) -> bool:
    """Whether two graphs' outputs agree within :data:`ORDINARY_RTOL` (NaN where both are NaN)."""
    return got.shape == expected.shape and np.allclose(got, expected, rtol=ORDINARY_RTOL, atol=0, equal_nan=True)


def _rewire(graph: Any, consumers: dict[str, list], old: str, new: str) -> None:
    """Make every consumer of tensor ``old`` read ``new`` instead."""
    for consumer in consumers.get(old, []):
        consumer.input[:] = [new if name == old else name for name in consumer.input]
    consumers.setdefault(new, []).extend(consumers.pop(old, []))


def ordinary_graph(general: Path) -> Path | None:
    """The graph of ``general`` for ordinary sizes (:func:`is_ordinary`), derived once; None if none.

    The exported graph serves every size, and so pays at every size for the sizes where the
    authors' function needs care: it computes each "same" padding from the input size and pads
    the full-resolution mask features by 3 x stride (six copies of a 64-channel full-size map) for
    the mask projections. At ordinary sizes the paddings are constants, folded here into their
    convolutions' own padding, and the mask projections take the authors' unpadded path, whose
    outputs the padded path's crop selects (the crops, which then keep everything, go too).
    Whatever is folded is found by evaluating the graph at two ordinary sizes, and the result is
    checked against the general graph at the first; :class:`CompletionSession` checks it again
    at each size it serves. A graph that fails the check is not cached, and a warning says so.
    """
    import onnx

    path = general.with_name(f"{general.stem}.ordinary.onnx")
    if path.is_file():
        return path
    model = onnx.load(os.fspath(general))
    graph = model.graph
    consumers: dict[str, list] = {}
    for node in graph.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)
    initialisers = {tensor.name for tensor in graph.initializer}
    pads = [node for node in graph.node if node.op_type == "Pad"]
    mode = {id(node): next((a.s.decode() for a in node.attribute if a.name == "mode"), "constant") for node in pads}
    dynamic = [node for node in pads if mode[id(node)] == "constant" and node.input[1] not in initialisers
               and len(node.input) < 3 and [c.op_type for c in consumers.get(node.output[0], [])] == ["Conv"]]
    sizes = ((96, 128), (160, 224))  # two ordinary sizes: what is the same at both is a constant
    values = [_tensor_values(model, [node.input[1] for node in dynamic], size) for size in sizes]
    removed = set()
    for node, first, second in zip(dynamic, *values):
        if not np.array_equal(first, second) or first[:2].any() or first[4:6].any():
            continue  # not a constant spatial padding at ordinary sizes: keep it
        conv = consumers[node.output[0]][0]
        conv.input[0] = node.input[0]
        for attribute in list(conv.attribute):
            if attribute.name in ("pads", "auto_pad"):
                conv.attribute.remove(attribute)
        conv.attribute.append(onnx.helper.make_attribute("pads", [int(v) for v in (*first[2:4], *first[6:8])]))
        removed.add(id(node))
    for node in pads:
        if mode[id(node)] == "edge":  # the mask projections' replicate padding
            _rewire(graph, consumers, node.output[0], node.input[0])
            removed.add(id(node))
    # The crops after the mask projections keep everything once the padding is gone.
    slices = [node for node in graph.node if node.op_type == "Slice" and id(node) not in removed]
    names = [name for node in slices for name in (node.input[0], node.output[0])]
    shapes = [[value.shape for value in _tensor_values(model, names, size)] for size in sizes]
    outputs = {output.name for output in graph.output}
    for index, node in enumerate(slices):
        if node.output[0] not in outputs and all(shape[2 * index] == shape[2 * index + 1] for shape in shapes):
            _rewire(graph, consumers, node.output[0], node.input[0])
            removed.add(id(node))
    kept = [node for node in graph.node if id(node) not in removed]
    while True:  # drop what only computed the paddings
        used = {name for node in kept for name in node.input} | outputs
        live = [node for node in kept if any(name in used for name in node.output)]
        if len(live) == len(kept):
            break
        kept = live
    del graph.node[:]
    graph.node.extend(kept)
    used = {name for node in kept for name in node.input}
    unused = [tensor for tensor in graph.initializer if tensor.name not in used]
    for tensor in unused:
        graph.initializer.remove(tensor)
    onnx.checker.check_model(model)
    output = graph.output[0].name
    expected, got = (_tensor_values(source, [output], sizes[0])[0] for source in (onnx.load(os.fspath(general)), model))
    if not _same_outputs(got, expected):
        log.warning("%s: the graph derived for ordinary sizes differs from it at %dx%d (largest relative difference "
                    "%.1e), so it was not cached; every size runs the general graph", general, *sizes[0],
                    _relative_difference(got, expected))
        return None  # another network's graph: the general one serves all sizes
    with atomic_paths(path) as (temporary,):
        onnx.save(model, os.fspath(temporary))
    return path


def _derived(onnx_path: Path, runtime: str, suffix: str) -> Path:
    """Where ``runtime``'s own form of ``onnx_path`` is cached, under the runtime's version."""
    return onnx_path.with_name(f"{onnx_path.stem}.{runtime}-{runtime_version(runtime)}{suffix}")


# ------------------------------------------------------------------------------- the engines
def _threads() -> int:
    """Intra-op threads for an exported runtime: as many as torch uses, so comparisons are fair."""
    return torch.get_num_threads()


class _OnnxRuntimeEngine:
    """An ONNX Runtime CPU session; its optimised graph is cached beside the ONNX file."""

    def __init__(self, path: Path, cache: bool = True, profile: str | None = None) -> None:
        import onnxruntime

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = _threads()
        options.inter_op_num_threads = 1
        options.log_severity_level = 3  # no warnings about the graph's unused initialisers
        if profile:
            options.enable_profiling, options.profile_file_prefix = True, profile
        source = path
        optimised = _derived(path, "onnxruntime", ".onnx")
        if cache and optimised.is_file():
            source = optimised
        elif cache:
            # The offline form: ORT's hardware-independent fusions (ENABLE_EXTENDED), saved once; the
            # layout changes of ENABLE_ALL depend on the CPU, so each load applies those itself.
            offline = onnxruntime.SessionOptions()
            offline.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
            offline.log_severity_level = 3
            with atomic_paths(optimised) as (temporary,):
                offline.optimized_model_filepath = os.fspath(temporary)
                onnxruntime.InferenceSession(os.fspath(path), offline, providers=["CPUExecutionProvider"])
            source = optimised
        self.session = onnxruntime.InferenceSession(os.fspath(source), options, providers=["CPUExecutionProvider"])
        self.output = self.session.get_outputs()[0].name

    def __call__(self, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
        return self.session.run([self.output], {"rgb": rgb, "depth": depth})[0]


@lru_cache(maxsize=None)
def _openvino_core() -> Any:
    """The process's one ``openvino.Core``, shared by every OpenVINO session.

    Each Core's CPU plugin installs an alternate signal stack on the thread that compiles, and
    restores the previous one when the Core is freed. Freed in another order than they were made,
    two Cores leave the thread pointing at an unmapped stack, and the next signal with a handler
    (Python's, e.g. the SIGCHLD handler of a DataLoader) kills the process with SIGSEGV. One Core,
    kept for the life of the process, never frees its stack.
    """
    return _openvino().Core()


def _openvino() -> Any:
    """The ``openvino`` module, imported with its usage telemetry off unless the user chose.

    ``import openvino`` sends a usage event to Intel by default; ``auto`` imports it without the
    user naming OpenVINO, so ``import dmzoo`` has set ``OPENVINO_TELEMETRY_OPTOUT=1`` (as
    ``ORT_DISABLE_TELEMETRY=1`` for ONNX Runtime) unless the user set it: see :mod:`dmzoo.privacy`.
    """
    import openvino

    return openvino


class _OpenVinoEngine:
    """An OpenVINO CPU model in fp32; its IR is cached beside the ONNX file.

    OpenVINO runs bf16 by default on CPUs with AVX512-BF16 or AMX, and saves IR as fp16 by
    default: both are turned off, so it computes the fp32 function.
    """

    def __init__(self, path: Path, cache: bool = True) -> None:
        openvino = _openvino()
        core = _openvino_core()
        ir = _derived(path, "openvino", ".xml")
        if cache and ir.is_file():
            model = core.read_model(os.fspath(ir))
        else:
            model = core.read_model(os.fspath(path))
            if cache:  # the weights first: the .xml says the pair is complete
                with atomic_paths(ir.with_suffix(".bin"), ir) as (_, temporary):
                    openvino.save_model(model, os.fspath(temporary), compress_to_fp16=False)  # and the .bin beside
        self.compiled = core.compile_model(model, "CPU", {"INFERENCE_PRECISION_HINT": "f32",
                                                         "PERFORMANCE_HINT": "LATENCY",
                                                         "INFERENCE_NUM_THREADS": _threads()})
        self.request = self.compiled.create_infer_request()

    def __call__(self, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
        result = self.request.infer({"rgb": rgb, "depth": depth})
        return np.array(result[self.compiled.output(0)], copy=True)  # the request reuses its buffer


# ----------------------------------------------------------------------------------- session
def _float32_array(values: np.ndarray | torch.Tensor) -> np.ndarray:
    """A C-contiguous float32 numpy array of ``values`` (a CPU tensor or an array)."""
    return np.ascontiguousarray(values.numpy() if isinstance(values, torch.Tensor) else values, np.float32)


def _on_device(network: nn.Module, device: str | torch.device | None) -> nn.Module:
    """``network`` if it is on ``device`` (or no device is asked), else a copy moved there.

    The caller's model is never moved, so a failure on the target device cannot strand its weights.
    """
    current = next(network.parameters()).device
    if device is None or torch.device(device) == current:
        return network
    target = torch.device(device)
    if target.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {str(device)!r} is not available (no CUDA GPU is visible to torch); "
                         "use device='cpu'")
    return copy.deepcopy(network).to(target)


class CompletionSession:
    """One model loaded on one runtime, for completing frame after frame.

    Args:
        model_or_checkpoint: any model reference (:mod:`dmzoo.reference`): a ``.ckpt``
            checkpoint, an exported ``.onnx`` file (run as is: its median alignment is part of
            the graph), a registered name, a pretrained tag, a ``DepthCompletionSystem`` or a zoo network.
        runtime: ``auto`` (see the module doc), ``torch``, ``onnxruntime`` or ``openvino``.
        align_median: median-align the prediction to the sensor; default: the module's setting
            (``False`` for a bare network).
        device: PyTorch's device; the exported runtimes run on the CPU.
        cache_dir: where the export is cached (default: beside the checkpoint; see the module doc).
        specialise: an exported runtime runs frames of ordinary sizes (:func:`is_ordinary`) on the
            graph derived for them (:func:`ordinary_graph`): the same function, faster. The first
            batch of each shape runs both graphs and compares them; where they differ, a warning
            says so and that shape runs the general graph.

    ``session(rgb, depth)`` completes a batch of arrays; :meth:`complete` one camera frame.
    ``runtime`` is the runtime it resolved to, ``align_median`` its alignment (None for an
    exported file, whose graph has it built in), ``onnx_path`` the graph an exported runtime runs.
    Only a checkpoint file is a model "from a file" for ``auto``: a name or a tag runs on PyTorch
    unless ``runtime`` names an exported one (its graph is then cached by the weights' hash).
    """

    def __init__(self, model_or_checkpoint: ModelLike, runtime: Runtime | None = None,
                 align_median: bool | None = None, device: str | torch.device | None = None,
                 cache_dir: str | os.PathLike | None = None, specialise: bool = True) -> None:
        reference = parse_reference(model_or_checkpoint)
        if reference.kind == "graph":
            if align_median is not None:
                raise ValueError(f"{reference.label}: an exported graph has its median alignment built in; drop "
                                 "align_median, or pass the checkpoint to export another")
            self.runtime = resolve_runtime(runtime, device=device)
            if self.runtime == "torch":
                raise ValueError(f"{reference.label} is an ONNX graph: run it with runtime='onnxruntime' or "
                                 "'openvino', or pass its checkpoint to run PyTorch")
            self.onnx_path, self.network, self.align_median = reference.path, None, None
        else:
            network, aligned = load_network(reference)
            self.align_median = aligned if align_median is None else bool(align_median)
            from_file = reference.kind == "checkpoint"
            self.runtime = resolve_runtime(runtime, from_file=from_file, device=device,
                                           exportable=not isinstance(network, ForeignDepthNet))
            if self.runtime == "torch":
                self.network = _on_device(network, device)
                self.onnx_path = None
            else:
                self.network = None
                self.onnx_path = cached_onnx(network, self.align_median, reference.path if from_file else None,
                                             cache_dir)
        if self.onnx_path is not None:
            engine = _OnnxRuntimeEngine if self.runtime == "onnxruntime" else _OpenVinoEngine
            self._engine = engine(self.onnx_path)
            ordinary = ordinary_graph(self.onnx_path) if specialise else None
            self._ordinary = engine(ordinary) if ordinary is not None else None
            self._ordinary_checked: dict[tuple[int, ...], bool] = {}  # batch shape -> the graphs agree there

    def __call__(self, rgb: np.ndarray | torch.Tensor, depth: np.ndarray | torch.Tensor) -> np.ndarray:
        """Completed depth in metres, N x 1 x H x W float32, from RGB in [0, 1] (N x 3 x H x W) and
        sensor depth in metres (N x 1 x H x W, 0 = missing)."""
        if self.network is not None:
            target = next(self.network.parameters()).device
            was_training = self.network.training
            try:
                result = self.network.eval().predict(torch.as_tensor(rgb).to(target),
                                                     torch.as_tensor(depth).to(target), align_median=self.align_median)
            finally:
                self.network.train(was_training)
            return result.float().cpu().numpy()
        rgb, depth = _float32_array(rgb), _float32_array(depth)
        if self._ordinary is None or not is_ordinary(*rgb.shape[-2:]):
            return self._engine(rgb, depth)
        shape = rgb.shape[:1] + rgb.shape[2:]
        agrees = self._ordinary_checked.get(shape)
        if agrees is False:
            return self._engine(rgb, depth)
        out = self._ordinary(rgb, depth)
        if agrees is None:
            expected = self._engine(rgb, depth)
            agrees = self._ordinary_checked[shape] = _same_outputs(out, expected)
            if not agrees:
                log.warning("%s: the graph for ordinary sizes differs from the general graph at batch %d, %dx%d under "
                            "%s (largest relative difference %.1e); batches of that shape run the general graph",
                            self.onnx_path, *shape, self.runtime, _relative_difference(out, expected))
                return expected
        return out

    def complete(self, rgb: np.ndarray, depth: np.ndarray, depth_scale: float | None = None,
                 invalid_value: int | None = UINT16_INVALID,
                 depth_range: tuple[float, float] | None = PLAUSIBLE_DEPTH_M) -> np.ndarray:
        """One camera frame, as :func:`dmzoo.inference.complete` takes and returns it: checked once
        (:func:`~dmzoo.frames.prepared_depth`), completed, and its completion checked."""
        return self.complete_checked(rgb, prepared_depth(rgb, depth, depth_scale, invalid_value, depth_range))

    def complete_checked(self, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """One frame already checked (a capture layout's read, or :meth:`complete`'s): ``rgb`` (H, W, 3)
        uint8 and ``depth`` (H, W) float32 metres -> (H, W) float32 metres, a non-finite prediction
        being an error."""
        return checked_prediction(self(rgb_to_tensor(rgb)[None], depth[None, None]))[0, 0]


@lru_cache(maxsize=4)
def _session_of_file(path: str, modified: int, size: int, runtime: str, align_median: bool | None,
                     device: str | None) -> CompletionSession:
    """A session per model file (and its modification time): repeated calls load it once."""
    return CompletionSession(path, runtime or None, align_median, device)


def session_for(model_or_checkpoint: ModelLike, runtime: Runtime | None = None, align_median: bool | None = None,
                device: str | torch.device | None = None) -> CompletionSession:
    """A session for ``dmzoo.complete``: a checkpoint or graph file is loaded once per process, any
    other reference at each call."""
    reference = parse_reference(model_or_checkpoint)
    if reference.path is None:
        return CompletionSession(reference, runtime, align_median, device)
    path = reference.path.resolve()
    stat = path.stat()
    return _session_of_file(os.fspath(path), stat.st_mtime_ns, stat.st_size, runtime or "", align_median,
                            None if device is None else str(device))


# ------------------------------------------------------------------------------------- int8
def _calibration_frames(folder: str | os.PathLike, depth_scale: float | None, limit: int) -> Iterator[dict]:
    """``{"rgb", "depth"}`` network inputs of the first ``limit`` frames of a ``folder`` layout
    (:class:`~dmzoo.data.layouts.folder.FolderSource`: ``rgb/`` + ``depth/``)."""
    from dmzoo.data.io import DataError
    from dmzoo.data.layouts.folder import FolderSource

    source = FolderSource(folder, depth_scale=depth_scale)
    if len(source) == 0:
        raise DataError(f"{source.root}: no calibration frames (no stem has both rgb/<stem>.jpg|png and "
                        "depth/<stem>.png|tif|npy)")
    for index in range(min(limit, len(source))):
        frame = source.read(index)
        yield {"rgb": rgb_to_tensor(frame.rgb)[None].numpy(), "depth": frame.depth[None, None]}


def quantize_int8(onnx_path: str | os.PathLike, output: str | os.PathLike, calibrate: str | os.PathLike,
                  depth_scale: float | None = None, frames: int = 32) -> Path:
    """Post-training static int8 quantisation of an exported graph, calibrated on the user's frames.

    ONNX Runtime's QDQ quantisation: int8 weights per output channel, uint8 activations whose
    ranges are the minima and maxima over the calibration frames (``calibrate``, a folder with
    ``rgb/`` and ``depth/``, the first ``frames`` stems). The result is a different function:
    ``benchmarks/inference.py`` measures its accuracy cost; it is an option, never the default.
    """
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.frames = _calibration_frames(calibrate, depth_scale, frames)

        def get_next(self) -> dict | None:
            return next(self.frames, None)

    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    with atomic_paths(output) as (temporary,), tempfile.TemporaryDirectory(prefix=f".{output.name}.",
                                                                           dir=output.parent) as scratch:
        prepared = os.path.join(scratch, "prepared.onnx")
        quant_pre_process(os.fspath(onnx_path), prepared, skip_symbolic_shape=True)
        quantize_static(prepared, os.fspath(temporary), Reader(), quant_format=QuantFormat.QDQ,
                        per_channel=True, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
    return output
