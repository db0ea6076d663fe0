"""The user's own RGB-D data: ``rgb/``, ``depth/`` and optional ``gt/`` folders with matching stems.

Layout under ``root``::

    rgb/<stem>.jpg|.jpeg|.png         colour
    depth/<stem>.png|.tif|.tiff|.npy  sensor depth; metres = stored value / depth_scale, 0 = missing
                                      (default: integer files in millimetres, float files in metres)
    gt/<stem>.png|...                 optional dense ground truth, same units (or gt_scale)
    splits/train.txt, splits/val.txt  optional: one stem per line (test.txt optional, else val)

Prediction (``predict_dataloader``) takes every frame, split files or not; validation and test
take the held-out frames.

Stems may contain sub-folders (``rgb/seq1/000010.jpg`` pairs with ``depth/seq1/000010.png``).
Without ``gt/`` the DataModule trains with the paper's strategy: input = emulated sensor made
from the real depth, target = the real depth. This is the fine-tuning path for custom data.

``layout`` reads a recorder's own capture folder instead (``tum``, ``redwood``, ``stray``,
``arkitscenes``, ``scannet_sens``, ``realsense``; see :mod:`dmzoo.data.layouts`), without ground
truth; ``root`` is then the capture folder, or the recording file of a one-file layout (a ``.bag``).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from dmzoo.data.datamodule import DepthDataModule, Split, holdout_indices
from dmzoo.data.io import DataError, require_dir
from dmzoo.data.layouts import LAYOUTS, CaptureSource, open_capture, split_capture
from dmzoo.data.layouts.base import Grid
from dmzoo.data.registry import register_datamodule
from dmzoo.data.sources import Discovery, PairedFileSource, PairedFrame, Problem

RGB_SUFFIXES = (".jpg", ".jpeg", ".png")
DEPTH_SUFFIXES = (".png", ".tif", ".tiff", ".npy")


def index_folder(folder: Path, suffixes: tuple[str, ...]) -> tuple[dict[str, Path], list[Problem]]:
    """Map stem (relative path without suffix) -> file; two files with one stem are a problem."""
    files: dict[str, Path] = {}
    problems: list[Problem] = []
    for path in sorted(folder.rglob("*")):
        if not path.is_file() or path.suffix.lower() not in suffixes:
            continue
        stem = path.relative_to(folder).with_suffix("").as_posix()
        if stem in files:
            problems.append(Problem(os.fspath(path), f"same stem as {files[stem]}; keep one file per frame"))
            continue
        files[stem] = path
    return files, problems


@register_datamodule("folder")
class RGBDFolderDataModule(DepthDataModule):
    """Your own RGB-D frames, for fine-tuning and evaluation.

    Args:
        root: the folder with ``rgb/``, ``depth/`` and optionally ``gt/`` and ``splits/``.
        depth_scale: stored depth units per metre (1000 for millimetre PNGs, 1 for metres); None:
            1000 for integer files, metres for float ``.tif``/``.npy`` files.
        gt_scale: ground-truth units per metre; None = ``depth_scale``.
        image_size: (H, W) to resize every frame to (colour by area averaging, depth by nearest
            neighbour); None keeps the depth resolution.
        resize_rgb_to_depth: allow colour of another resolution (same aspect ratio) and resize it
            onto the depth grid (a registered colour camera with more pixels, as in ScanNet).
        val_fraction: without ``splits/``, the share of sorted stems held out (evenly spread, see
            :func:`~dmzoo.data.base.holdout_indices`) for validation and test. Prediction takes
            every frame.
        input_mode: default ``"sensor"`` with ``gt/``, else ``"emulate_from_sensor"`` (the paper's
            no-ground-truth training).
        eval_input_mode: default: the same as ``input_mode``.
        layout: ``"folder"`` (this layout) or a capture layout of :mod:`dmzoo.data.layouts`, which
            reads its own depth units and ignores ``depth_scale``, ``gt_scale`` and
            ``resize_rgb_to_depth``.
        stride: keep every ``stride``-th frame (sorted stems, or capture order).
        confidence_threshold: capture layouts with confidence maps: readings below it count as
            missing, in the input and in the training target; None = the layout's default.
        grid: capture layouts: ``"depth"`` puts colour onto the depth grid, ``"rgb"`` depth onto
            the colour grid (nearest, never blending depths); None: the layout's own default
            (``"depth"``; ``"rgb"`` for ``realsense``).
        layout_options: further arguments of the layout's reader (e.g. ``{"camera": "freiburg2"}``
            for ``tum``).
        **kwargs: shared options of :class:`~dmzoo.data.base.DepthDataModule`.
    """

    dataset_name = "RGB-D folder"
    metric_kind = "indoor"

    def __init__(self, root: str | os.PathLike, *, depth_scale: float | None = None, gt_scale: float | None = None,
                 image_size: tuple[int, int] | None = None, resize_rgb_to_depth: bool = False,
                 val_fraction: float = 0.1, input_mode: str | None = None, layout: str = "folder",
                 stride: int = 1, confidence_threshold: int | None = None, grid: Grid | None = None,
                 layout_options: dict[str, Any] | None = None, **kwargs: Any) -> None:
        if int(stride) < 1:
            raise ValueError(f"stride must be >= 1 (keep every stride-th frame), got {stride}")
        self.stride = int(stride)
        self.capture = None if layout == "folder" else open_capture(
            layout, root if LAYOUTS.get(layout, CaptureSource).recording_file else require_dir(
                root, f"{self.dataset_name} root", "pass the capture folder"), stride=stride,
            confidence_threshold=confidence_threshold, grid=grid, image_size=image_size, **(layout_options or {}))
        root_path = self.capture.root if self.capture is not None else require_dir(
            root, f"{self.dataset_name} root", "pass the folder holding rgb/ and depth/")
        self.has_gt = self.capture is None and (root_path / "gt").is_dir()
        super().__init__(root, input_mode=input_mode or ("sensor" if self.has_gt else "emulate_from_sensor"),
                         **kwargs)
        if any(scale is not None and not scale > 0 for scale in (depth_scale, gt_scale)):
            raise ValueError(f"depth_scale and gt_scale must be positive (stored units per metre), got "
                             f"{depth_scale}, {gt_scale}")
        holdout_indices(0, val_fraction)  # validates the fraction
        self.depth_scale = None if depth_scale is None else float(depth_scale)
        self.gt_scale = float(gt_scale) if gt_scale is not None else self.depth_scale
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        self.resize_rgb_to_depth = bool(resize_rgb_to_depth)
        self.val_fraction = float(val_fraction)
        self._check_modes_possible(has_sensor=True, has_gt=self.has_gt)

    def _require_root(self, root: str | os.PathLike | None) -> Path:
        """A capture layout's root as its reader resolved it (a recording may be one file)."""
        return self.capture.root if self.capture is not None else super()._require_root(root)

    def _split_stems(self, split: str, stems: list[str]) -> list[str]:
        if split == "predict":
            return stems
        split_dir = self.root / "splits"
        if (split_dir / "train.txt").is_file():
            name = {"train": "train", "val": "val", "test": "test"}[split]
            path = split_dir / f"{name}.txt"
            if name == "test" and not path.is_file():
                path = split_dir / "val.txt"
            if not path.is_file():
                raise DataError(f"{path}: split file does not exist; {split_dir / 'train.txt'} exists, so "
                                "splits/ must also list the val stems (one per line)")
            return [line.strip() for line in path.read_text().splitlines() if line.strip()]
        held = set(holdout_indices(len(stems), self.val_fraction))
        if split == "train":
            return [stem for i, stem in enumerate(stems) if i not in held]
        return [stem for i, stem in enumerate(stems) if i in held]

    def discover(self, split: Split) -> Discovery:
        if self.capture is not None:
            return split_capture(self.capture, split, self.val_fraction)
        rgb_dir = require_dir(self.root / "rgb", "colour folder", "put the colour images in <root>/rgb/")
        depth_dir = require_dir(self.root / "depth", "depth folder", "put the depth maps in <root>/depth/")
        rgb_files, problems = index_folder(rgb_dir, RGB_SUFFIXES)
        depth_files, depth_problems = index_folder(depth_dir, DEPTH_SUFFIXES)
        problems += depth_problems
        gt_files: dict[str, Path] = {}
        if self.has_gt:
            gt_files, gt_problems = index_folder(self.root / "gt", DEPTH_SUFFIXES)
            problems += gt_problems
        for stem in sorted(set(depth_files) - set(rgb_files)):
            problems.append(Problem(os.fspath(depth_files[stem]), f"depth map has no colour image "
                                    f"{rgb_dir / stem}.(jpg|jpeg|png)"))
        frames: list[PairedFrame] = []
        for stem in self._split_stems(split, sorted(rgb_files)[::self.stride]):
            rgb = rgb_files.get(stem)
            if rgb is None:
                problems.append(Problem(os.fspath(rgb_dir / stem), "listed stem has no colour image "
                                        f"({'/'.join(RGB_SUFFIXES)})"))
                continue
            sensor = depth_files.get(stem)
            gt = gt_files.get(stem)
            if sensor is None:
                problems.append(Problem(os.fspath(rgb), f"colour image has no depth map {depth_dir / stem}"
                                        f".({'|'.join(s.lstrip('.') for s in DEPTH_SUFFIXES)})"))
            if self.has_gt and gt is None:
                problems.append(Problem(os.fspath(rgb), f"colour image has no ground truth in {self.root / 'gt'}"))
            if sensor is not None and (gt is not None or not self.has_gt):
                frames.append(PairedFrame(stem, rgb, sensor, gt))
        source = PairedFileSource(frames, has_gt=self.has_gt, depth_scale=self.depth_scale, gt_scale=self.gt_scale,
                                  image_size=self.image_size, exact_rgb=not self.resize_rgb_to_depth)
        return Discovery(source, problems)
