"""Can every DataModule keep a GPU training DM-LRN-B4 busy? Frames per second per worker, with 8 workers, and the GPU's.

For every DataModule of dmzoo this writes a fixture in the real file formats and sizes
(``tests/fixtures``) into a temporary folder and times two epochs of its ``train_dataloader()``:
Matterport3D, ScanNet, NYUv2 labelled (semi-dense, and the sparse protocol from the labelled file
and from Ma & Karaman's h5 files), NYUv2 raw (without caches, with ``cache_dir``, and with
``cache_dir`` plus a segmentation disk cache), KITTI, an ``rgb/ depth/ gt/`` folder, the embedded
sample, and ``RGBDFolderDataModule(layout=...)`` for each capture layout of
``dmzoo.data.layouts.LAYOUTS`` that has a fixture writer (a layout without one is named and
skipped).

The loaders run with ``num_workers=0`` and torch, OpenCV and BLAS at one thread, so this process
does the work of one DataLoader worker on one core; rates are frames per CPU-second of the
process (another job on a shared machine then does not lower them). Epoch 1 starts with every
cache empty; epoch 2 is the steady state. Emulated inputs (``emulate_*`` modes) get a
segmentation cache without its memory tier (a real epoch does not fit in it) and with a disk tier
in the temporary folder (``emulator_kwargs={"cache": FOLDER}`` in a config): epoch 1 pays the
segmentation, epoch 2 reads it back. "8 workers" is 8 times epoch 2's rate: eight free cores,
workers sharing nothing but the disk.

The GPU's rate: the training FLOPs of one DM-LRN-B4 frame, three times its forward's
(``torch.utils.flop_counter``: forward, and backward's two products per layer), against a
sustained bf16 throughput, ``--gpu-tflops`` (989.4: an H100 SXM's dense bf16 tensor-core peak)
times ``--gpu-utilisation`` (0.03: EfficientNet-style networks, whose depthwise convolutions and
full-resolution decoder are memory-bound, reach a few percent of that peak). Frames of another
size than 256x320 cost in proportion to their pixels. ``--gpu-fps`` replaces the estimate by a
measured rate at 256x320 (``benchmarks/gpu.py`` prints one). The last line compares NYUv2 raw with
and without its caches and names every pipeline that 8 workers cannot keep up with.

    python benchmarks/dataloading.py              # about 3 minutes on a 2-core CPU
    python benchmarks/dataloading.py --quick      # tiny fixtures, seconds: checks that it runs
"""
from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from fixtures import captures  # noqa: E402
from fixtures import datasets as fixtures  # noqa: E402
from fixtures.nyuv2_raw import write_nyuv2_raw_sequence  # noqa: E402

import dmzoo  # noqa: E402
from dmzoo.data import (KittiDepthCompletionDataModule, MatterportDataModule, MotorcycleDataModule,  # noqa: E402
                        NYUv2DataModule, NYUv2RawDataModule, RGBDFolderDataModule, ScanNetDataModule)
from dmzoo.data.emulation import SegmentationCache  # noqa: E402
from dmzoo.data.layouts import LAYOUTS  # noqa: E402

PAPER_PIXELS = 256 * 320
WORKERS = 8


@dataclass
class Pipeline:
    """One row: a DataModule built by ``build(folder)`` (``folder``: this row's own cache folder);
    ``real_size``: False where the fixture's frames are too small for the GPU's rate to mean anything."""

    name: str
    build: Callable[[Path], object]
    real_size: bool = True


def segmentation_cache(folder: Path) -> dict:
    """``emulator_kwargs`` for a segmenting emulator: no memory tier, a disk tier in ``folder``."""
    return {"cache": SegmentationCache(max_bytes=0, directory=folder / "segments")}


ROSBAG_FIXTURE = "rosbag"
"""The layout whose fixture writer (tests/fixtures/rosbags.py) has only its own 12x16 frames."""


def capture_writers(quick: bool) -> dict[str, Callable[[Path, int], Path]]:
    """Layout -> ``write(folder, frames) -> capture root``; the real sizes unless ``quick``."""
    real = {"tum": {"size": (480, 640)}, "redwood": {"size": (480, 640)},
            "stray": {"video_size": (1440, 1920), "depth_size": (192, 256), "gop": 30},
            "arkitscenes": {"size": (192, 256)},
            "scannet_sens": {"color_size": (968, 1296), "depth_size": (480, 640)}}
    writers = {}
    for layout, writer in captures.WRITERS.items():
        options = {} if quick or layout not in real else {**real[layout], "textured": True}
        writers[layout] = lambda folder, frames, writer=writer, options=options: writer(folder, frames,
                                                                                        **options).root

    def rosbag(folder: Path, frames: int) -> Path:  # the fixture's own 12x16 frames, at any setting
        from fixtures.rosbags import write_bag

        folder.mkdir(parents=True)
        write_bag(folder / "capture.bag", "ros1", frames)
        return folder

    writers[ROSBAG_FIXTURE] = rosbag
    return writers


def pipelines(root: Path, args: argparse.Namespace) -> list[Pipeline]:
    """Write every fixture under ``root`` and return the rows to time."""
    frames, batch, quick = args.frames, args.batch_size, args.quick
    common = {"batch_size": batch, "num_workers": 0}
    rows = []

    fixtures.write_matterport(root / "matterport", extra_train=max(frames - 3, 0), smooth=True)
    rows.append(Pipeline("Matterport3D, sensor + augment", lambda _: MatterportDataModule(
        root / "matterport", augment=True, **common)))

    scannet_sizes = {"color_size": (96, 128), "depth_size": (48, 64)} if quick else {}
    fixtures.write_scannet(root / "scannet", {"scene0000_00": frames, "scene0001_00": 2}, **scannet_sizes)
    rows.append(Pipeline("ScanNet, sensor", lambda _: ScanNetDataModule(root / "scannet", test_fraction=0.5,
                                                                        **common), real_size=not quick))

    fixtures.write_nyuv2_labeled(root / "nyu", count=frames, train=tuple(range(1, frames + 1)), test=(1,))
    rows.append(Pipeline("NYUv2 labelled, felzenszwalb", lambda folder: NYUv2DataModule(
        root / "nyu", emulator="felzenszwalb", emulator_kwargs=segmentation_cache(folder), **common)))
    rows.append(Pipeline("NYUv2 labelled, sparse 500 points", lambda _: NYUv2DataModule(
        root / "nyu", protocol="sparse", **common)))
    fixtures.write_nyuv2_sparse(root / "nyu_h5", train={"bedroom_0001": frames}, val=1)
    rows.append(Pipeline("NYUv2 sparse, Ma & Karaman h5", lambda _: NYUv2DataModule(
        root / "nyu_h5", protocol="sparse", sparse_source="ma_karaman", **common)))

    write_nyuv2_raw_sequence(root / "nyu_raw", frames)
    raw = {"val_fraction": 0, "emulator": "felzenszwalb", **common}
    rows.append(Pipeline("NYUv2 raw, no caches", lambda _: NYUv2RawDataModule(
        root / "nyu_raw", emulator_kwargs={"cache": SegmentationCache(max_bytes=0)}, **raw)))
    rows.append(Pipeline("NYUv2 raw, cache_dir", lambda folder: NYUv2RawDataModule(
        root / "nyu_raw", cache_dir=folder / "frames", emulator_kwargs={"cache": SegmentationCache(max_bytes=0)},
        **raw)))
    rows.append(Pipeline("NYUv2 raw, cache_dir + segments", lambda folder: NYUv2RawDataModule(
        root / "nyu_raw", cache_dir=folder / "frames", emulator_kwargs=segmentation_cache(folder), **raw)))

    kitti_size = (64, 256) if quick else (375, 1242)
    fixtures.write_kitti(root / "kitti", root / "kitti_raw", frame_size=kitti_size)
    rows.append(Pipeline("KITTI, sensor, crop + flip", lambda _: KittiDepthCompletionDataModule(
        root / "kitti", root / "kitti_raw", train_crop=(32, 128) if quick else (256, 1216), **common),
        real_size=not quick))

    fixtures.write_rgbd_folder(root / "folder", frames, size=(48, 64) if quick else (480, 640), with_gt=True)
    rows.append(Pipeline("folder rgb/ depth/ gt/, sensor", lambda _: RGBDFolderDataModule(
        root / "folder", val_fraction=0, **common), real_size=not quick))

    crop = (48, 64) if quick else (256, 320)
    rows.append(Pipeline("embedded sample, felzenszwalb", lambda folder: MotorcycleDataModule(
        crop_size=crop, batch_size=batch, samples_per_epoch=frames, emulator_kwargs=segmentation_cache(folder)),
        real_size=not quick))

    writers = capture_writers(quick)
    for layout in LAYOUTS:
        if layout not in writers:
            print(f"capture layout {layout!r}: skipped, no fixture writer (add one to tests/fixtures/captures.py "
                  f"WRITERS)")
            continue
        capture = writers[layout](root / "captures" / layout, frames)
        rows.append(Pipeline(f"capture {layout}, felzenszwalb", lambda folder, layout=layout, capture=capture:
                             RGBDFolderDataModule(capture, layout=layout, val_fraction=0,
                                                  emulator_kwargs=segmentation_cache(folder), **common),
                             real_size=not quick and layout != ROSBAG_FIXTURE))
    return rows


def epoch_rates(datamodule, epochs: int) -> tuple[list[float], tuple[int, int]]:
    """Frames per CPU-second of each full pass over the training loader, and the frame (H, W)."""
    loader = datamodule.train_dataloader()
    rates = []
    for _ in range(epochs):
        start, count = time.process_time(), 0
        for batch in loader:
            count += batch["rgb"].shape[0]
            size = tuple(batch["rgb"].shape[-2:])
        rates.append(count / (time.process_time() - start))
    return rates, size


def gpu_rate(args: argparse.Namespace) -> tuple[float, str]:
    """(DM-LRN-B4 training frames per second at 256x320 on the GPU, how it was found)."""
    if args.gpu_fps:
        return args.gpu_fps, f"GPU rate {args.gpu_fps:.0f} frames/s at 256x320, as given (--gpu-fps)"
    size = (64, 80) if args.quick else (256, 320)  # FLOPs grow with the pixels; --quick counts a small frame
    forward = dmzoo.create_model("dm_lrn_b4").forward_gflop(size) * PAPER_PIXELS / (size[0] * size[1])
    sustained = args.gpu_tflops * args.gpu_utilisation
    rate = sustained * 1e3 / (3 * forward)
    counted = "" if size == (256, 320) else f", counted at {size[0]}x{size[1]} and scaled by pixels"
    return rate, (f"GPU rate: dm_lrn_b4 trains on 3 x {forward:.2f} = {3 * forward:.1f} GFLOP per 256x320 frame "
                  f"(torch.utils.flop_counter forward x3 for forward + backward{counted}); assumed sustained bf16 "
                  f"{args.gpu_tflops:.1f} TFLOP/s x {args.gpu_utilisation:.0%} utilisation = {sustained:.1f} TFLOP/s "
                  f"-> {rate:.0f} frames/s at 256x320, in proportion to pixels at other sizes")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=16, help="training frames per fixture")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--gpu-tflops", type=float, default=989.4,
                        help="the GPU's dense bf16 peak, TFLOP/s (989.4: H100 SXM)")
    parser.add_argument("--gpu-utilisation", type=float, default=0.03,
                        help="share of that peak DM-LRN-B4 training sustains")
    parser.add_argument("--gpu-fps", type=float, help="a measured DM-LRN-B4 training rate at 256x320 instead")
    parser.add_argument("--quick", action="store_true", help="4 frames per tiny fixture, batch 2: checks that it runs")
    args = parser.parse_args(argv)
    if args.quick:
        args.frames, args.batch_size = 4, 2
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    rows = []
    with tempfile.TemporaryDirectory(prefix="dmzoo_bench_") as folder:
        root = Path(folder)
        for index, pipeline in enumerate(pipelines(root / "data", args)):
            rates, size = epoch_rates(pipeline.build(root / "caches" / str(index)), args.epochs)
            rows.append((pipeline.name, size, rates, pipeline.real_size))
    rate, how = gpu_rate(args)
    print(how)
    print(f"one worker = this process, 1 thread, frames per CPU-second; {WORKERS} workers = {WORKERS} x epoch "
          f"{args.epochs}; {args.frames} frames per fixture, batch {args.batch_size}")
    header = (f"{'pipeline':<36} {'frame':>9} " + " ".join(f"{f'epoch {i + 1}':>8}" for i in range(args.epochs))
              + f" {f'{WORKERS} workers':>10} {'GPU needs':>10} {'feeds':>7}")
    print(header)
    print("-" * len(header))
    starved = []
    for name, (height, width), rates, real_size in rows:
        needed = rate * PAPER_PIXELS / (height * width)
        supplied = WORKERS * rates[-1]
        if supplied < needed and real_size:
            starved.append(name)
        verdict = f"{supplied / needed:>6.2f}x" if real_size else f"{'tiny':>7}"
        print(f"{name:<36} {height:>4}x{width:<4} " + " ".join(f"{r:>8.1f}" for r in rates)
              + f" {supplied:>10.0f} {needed:>10.0f} {verdict}")
    steady = {name: rates[-1] for name, _, rates, _ in rows}
    uncached, cached = steady["NYUv2 raw, no caches"], steady["NYUv2 raw, cache_dir + segments"]
    print(f"NYUv2 raw per worker: cache_dir + segments {cached:.1f} frames/s vs no caches {uncached:.1f} "
          f"({cached / uncached:.0f}x, cache_dir alone {steady['NYUv2 raw, cache_dir'] / uncached:.1f}x); "
          f"{WORKERS} workers cannot feed the GPU: " + ("; ".join(starved) or "none")
          + ("" if all(row[3] for row in rows) else " (rows marked tiny: fixture frames too small to judge)"))


if __name__ == "__main__":
    main()
