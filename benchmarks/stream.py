"""Live completion on this machine: a recording played through ``dmzoo stream``'s source, buffer and report.

Plays ``--playback`` (default: the real D435 recording ``tests/data/recordings/realsense_d435_640x480.bag``,
with ``max_time_difference=0.3`` since it was recorded at 6 fps; with ``--quick`` a TUM sequence
that the test fixtures write, 4 frames at 48x64 on PyTorch) twice with one
:class:`~dmzoo.runtimes.CompletionSession`:

* real time: paced by the recording's frame times; the newest frame is completed and the ones
  the model cannot keep up with are dropped (``dmzoo stream``);
* offline: no pacing, every frame completed (``dmzoo stream --no-realtime``).

Each prints ``dmzoo.stream``'s report line: frames delivered, completed and dropped, frames per
second completed, and the latency from a frame's arrival to its completed depth (median, p95).
The first lines give the CPU (``lscpu``'s model name), the recording and the runtime.

The model is ``--checkpoint``, else ``dm_lrn_b0`` (``DepthCompletionSystem``'s default) with
random weights (the speed does not depend on their values), saved once in ``--cache``; under
``auto`` its export (30 to 60 s on a 2-core CPU) is cached beside it and paid once.

    python benchmarks/stream.py                       # the default recording, runtime auto
    python benchmarks/stream.py --playback take.bag   # any recording a capture layout reads
    python benchmarks/stream.py --quick               # checks that it runs (a few seconds)
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from fixtures import captures as fixtures  # noqa: E402

from dmzoo import DepthCompletionSystem  # noqa: E402
from dmzoo.data.layouts import LAYOUTS, open_capture  # noqa: E402
from dmzoo.runtimes import CompletionSession  # noqa: E402
from dmzoo.stream import Playback, playback_layout, run_stream, warm_up  # noqa: E402

REALSENSE_BAG = ROOT / "tests" / "data" / "recordings" / "realsense_d435_640x480.bag"


def cpu_name() -> str:
    """``lscpu``'s model name (or why there is none)."""
    try:
        lines = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError) as error:
        return f"unknown (lscpu: {error})"
    return next((line.split(":", 1)[1].strip() for line in lines if line.startswith("Model name")), "unknown")


def default_recording(folder: Path, frames: int, quick: bool) -> tuple[Path, str, dict]:
    """The real RealSense bag where its layout exists (recorded at 6 fps: its two depth frames are
    0.10 s from its one colour frame), else or with ``quick`` a written TUM sequence:
    (path, layout, layout options)."""
    if "realsense" in LAYOUTS and not quick:
        return REALSENSE_BAG, "realsense", {"max_time_difference": 0.3}
    capture = fixtures.write_tum(folder, frames, size=(48, 64) if quick else (480, 640), textured=True)
    return capture.root, "tum", {}


def default_checkpoint(cache: Path) -> Path:
    """A dm_lrn_b0 checkpoint with seeded random weights, written once into ``cache``."""
    path = cache / "stream-dm_lrn_b0.ckpt"
    if not path.is_file():
        torch.manual_seed(0)
        module = DepthCompletionSystem(model="dm_lrn_b0").eval()
        cache.mkdir(parents=True, exist_ok=True)
        torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
                    "pytorch-lightning_version": "2.6.0"}, path)
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--playback", type=Path, help="a recording (default: see the module doc)")
    parser.add_argument("--layout", help="its capture layout (default: by suffix, as dmzoo stream)")
    parser.add_argument("--frames", type=int, default=90, help="frames of the TUM sequence, where one is written (default 90: 3 s)")
    parser.add_argument("--checkpoint", type=Path, help="the model (default: dm_lrn_b0, random weights)")
    parser.add_argument("--runtime", default=None, help="auto (default), torch, onnxruntime or openvino")
    parser.add_argument("-o", "--option", action="append", default=[], metavar="KEY=VALUE",
                        help="a capture layout option, e.g. -o max_time_difference=0.3 for the D435 .bag")
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "dmzoo-bench",
                        help="where the default checkpoint and its export are kept")
    parser.add_argument("--quick", action="store_true",
                        help="4 TUM frames at 48x64 on PyTorch: checks that it runs (a few seconds)")
    args = parser.parse_args(argv)
    if args.quick:
        args.frames, args.runtime = 4, args.runtime or "torch"
    with tempfile.TemporaryDirectory() as folder:
        if args.playback is None:
            path, layout, options = default_recording(Path(folder), args.frames, args.quick)
        else:
            path, layout, options = args.playback, playback_layout(args.playback, args.layout), {}
        from dmzoo.data.verify import parse_option

        options.update(parse_option(text) for text in args.option)
        source = open_capture(layout, path, **options)
        checkpoint = args.checkpoint or default_checkpoint(args.cache)
        session = CompletionSession(checkpoint, args.runtime)
        height, width = source.read(0).depth.shape
        seconds = source.time(len(source) - 1) - source.time(0) if source.time(0) is not None else None
        span = f", {seconds:.2f} s recorded" if seconds is not None else ""
        print(f"CPU: {cpu_name()}; torch threads {torch.get_num_threads()}")
        print(f"recording: {path} ({layout}, {len(source)} frames of {width}x{height}{span}); model {checkpoint.name}, "
              f"runtime {session.runtime}")

        def complete(rgb, depth):
            return session.complete(rgb, depth)

        warm_up(complete, height, width)
        for realtime in (True, False):
            report = run_stream(Playback(source, realtime=realtime), complete, realtime=realtime)
            print(report.line())


if __name__ == "__main__":
    main()
