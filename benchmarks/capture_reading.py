"""Frames per second read from each capture layout, against the dm_lrn_b0 forward rate.

Can the capture readers keep a DM-LRN busy at inference? This script writes one synthetic
capture per layout into a temporary folder, in the real file formats and at the real
resolutions (``tests/fixtures/captures.py``, textured colour):

* ``tum``, ``redwood``: 640x480 colour PNG / JPEG and 16-bit depth PNG;
* ``stray``: a 1920x1440 HEVC ``rgb.mp4`` (a keyframe every 30 frames) with 256x192 depth and
  confidence PNGs;
* ``arkitscenes``: 256x192 colour, depth and confidence PNGs, one ``.pincam`` per frame;
* ``scannet_sens``: one ``.sens`` file, 1296x968 JPEG colour and 640x480 zlib depth.

For each it times indexing (``len(source)``) and reading every frame in order with the default
options (colour onto the depth grid), then the same frames in a shuffled order (every read
seeks; for ``stray`` that means decoding from the previous keyframe). Then it times the
``dm_lrn_b0`` forward pass (batch 1, eval, no gradient) at each layout's frame size on this
machine, so the last column says how many model passes one second of reading feeds.

Run: ``python benchmarks/capture_reading.py`` (``--help`` for options; ``--quick``: tiny captures,
seconds). Wall clocks
(``time.perf_counter``); on a GPU, CUDA is synchronised before every reading.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from fixtures import captures as fixtures  # noqa: E402

import dmzoo  # noqa: E402
from dmzoo.data.layouts import open_capture  # noqa: E402


def write_captures(folder: Path, frames: int, real: bool = True) -> list[fixtures.Capture]:
    """One capture per layout at its real resolution, or (``real=False``) at the fixtures' tiny one."""
    if not real:
        return [writer(folder / layout, frames) for layout, writer in fixtures.WRITERS.items()]
    return [
        fixtures.write_tum(folder, frames, size=(480, 640), textured=True),
        fixtures.write_redwood(folder / "redwood", frames, size=(480, 640), textured=True),
        fixtures.write_stray(folder / "stray", frames, video_size=(1440, 1920), depth_size=(192, 256),
                             textured=True, gop=30),
        fixtures.write_arkitscenes(folder / "arkitscenes", frames, size=(192, 256), textured=True),
        fixtures.write_sens(folder / "scannet", frames, color_size=(968, 1296), depth_size=(480, 640),
                            textured=True),
    ]


def reading_rates(capture: fixtures.Capture, seed: int) -> tuple[float, float, float, tuple[int, int]]:
    """(indexing ms, frames/s in order, frames/s shuffled, frame (H, W)) with a fresh reader each."""
    start = time.perf_counter()
    source = open_capture(capture.layout, capture.root)
    count = len(source)
    index_ms = 1000 * (time.perf_counter() - start)
    start = time.perf_counter()
    for i in range(count):
        size = source.read(i).depth.shape
    in_order = count / (time.perf_counter() - start)
    shuffled_source = open_capture(capture.layout, capture.root)
    order = np.random.default_rng(seed).permutation(len(shuffled_source))
    start = time.perf_counter()
    for i in order:
        shuffled_source.read(int(i))
    shuffled = count / (time.perf_counter() - start)
    return index_ms, in_order, shuffled, size


def forward_rate(size: tuple[int, int], runs: int, device: torch.device) -> float:
    """dm_lrn_b0 forward passes per second at batch 1 (one warm-up pass first)."""
    model = dmzoo.create_model("dm_lrn_b0").to(device).eval()
    rgb = torch.rand(1, 3, *size, device=device)
    depth = torch.rand(1, 1, *size, device=device) * 4
    times = []
    with torch.no_grad():
        for _ in range(runs + 1):
            if device.type == "cuda":
                torch.cuda.synchronize()
            start = time.perf_counter()
            model(rgb, depth)
            if device.type == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - start)
    return 1.0 / statistics.median(times[1:])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30, help="frames per synthetic capture")
    parser.add_argument("--model-runs", type=int, default=3, help="timed forward passes per frame size")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--quick", action="store_true",
                        help="2 frames per capture at the fixtures' tiny sizes, 1 forward pass: checks that it runs")
    args = parser.parse_args(argv)
    if args.quick:
        args.frames, args.model_runs = 2, 1
    device = torch.device(args.device)
    with tempfile.TemporaryDirectory() as folder:
        captures = write_captures(Path(folder), args.frames, real=not args.quick)
        rows = [(capture.layout, *reading_rates(capture, seed)) for seed, capture in enumerate(captures)]
    model_rates = {size: forward_rate(size, args.model_runs, device) for size in sorted({row[4] for row in rows})}
    print(f"torch threads: {torch.get_num_threads()}, model device: {args.device}, {args.frames} frames per capture")
    print(f"{'layout':<13} {'frame':>9} {'index ms':>9} {'in order/s':>11} {'shuffled/s':>11} "
          f"{'model/s':>8} {'in order / model':>17}")
    for layout, index_ms, in_order, shuffled, size in rows:
        model = model_rates[size]
        print(f"{layout:<13} {size[0]:>4}x{size[1]:<4} {index_ms:>9.1f} {in_order:>11.1f} {shuffled:>11.1f} "
              f"{model:>8.2f} {in_order / model:>16.1f}x")


if __name__ == "__main__":
    main()
