"""The user's own RGB-D data: ``rgb/``, ``depth/`` and optional ``gt/`` folders with matching stems.

Layout under ``root`` (read by the ``folder`` capture layout,
:class:`~dmzoo.data.layouts.folder.FolderSource`, whose doc has the details)::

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
from dmzoo.data.layouts.folder import FolderSource
from dmzoo.data.registry import register_datamodule
from dmzoo.data.sources import Discovery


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
            :func:`~dmzoo.data.datamodule.holdout_indices`) for validation and test. Prediction takes
            every frame.
        input_mode: default ``"sensor"`` with ``gt/``, else ``"emulate_from_sensor"`` (the paper's
            no-ground-truth training).
        eval_input_mode: default: the same as ``input_mode``.
        layout: ``"folder"`` (this layout) or another capture layout of :mod:`dmzoo.data.layouts`,
            which reads its own depth units and ignores ``depth_scale``, ``gt_scale`` and
            ``resize_rgb_to_depth``.
        stride: keep every ``stride``-th frame (sorted stems, a split file's order, or capture order).
        confidence_threshold: capture layouts with confidence maps: readings below it count as
            missing, in the input and in the training target; None = the layout's default.
        grid: capture layouts: ``"depth"`` puts colour onto the depth grid, ``"rgb"`` depth onto
            the colour grid (nearest, never blending depths); None: the layout's own default
            (``"depth"``; ``"rgb"`` for ``realsense``).
        layout_options: further arguments of the layout's reader (e.g. ``{"camera": "freiburg2"}``
            for ``tum``, ``{"intrinsics": [fx, fy, cx, cy]}`` for ``folder``).
        **kwargs: shared options of :class:`~dmzoo.data.datamodule.DepthDataModule`.
    """

    dataset_name = "RGB-D folder"
    metric_kind = "indoor"

    def __init__(self, root: str | os.PathLike, *, depth_scale: float | None = None, gt_scale: float | None = None,
                 image_size: tuple[int, int] | None = None, resize_rgb_to_depth: bool = False,
                 val_fraction: float = 0.1, input_mode: str | None = None, layout: str = "folder",
                 stride: int = 1, confidence_threshold: int | None = None, grid: Grid | None = None,
                 layout_options: dict[str, Any] | None = None, **kwargs: Any) -> None:
        reading = dict(stride=stride, confidence_threshold=confidence_threshold, grid=grid, image_size=image_size,
                       **(layout_options or {}))
        self.capture: CaptureSource | None = None
        if layout == "folder":
            root_path = require_dir(root, f"{self.dataset_name} root", "pass the folder holding rgb/ and depth/")
        else:
            self.capture = open_capture(layout, root if LAYOUTS.get(layout, CaptureSource).recording_file else
                                        require_dir(root, f"{self.dataset_name} root", "pass the capture folder"),
                                        **reading)
            root_path = self.capture.root
        self.has_gt = layout == "folder" and (root_path / "gt").is_dir()
        super().__init__(root, input_mode=input_mode or ("sensor" if self.has_gt else "emulate_from_sensor"),
                         **kwargs)
        holdout_indices(0, val_fraction)  # validates the fraction
        self.val_fraction = float(val_fraction)
        self._check_modes_possible(has_sensor=True, has_gt=self.has_gt)
        if layout == "folder":
            taken = sorted({"depth_scale", "gt_scale", "with_gt", "exact_sizes", "stems"} & set(layout_options or {}))
            if taken:
                raise ValueError(f"layout_options {', '.join(taken)}: the DataModule sets these for the folder layout "
                                 "(depth_scale and gt_scale are its own parameters, resize_rgb_to_depth gives "
                                 "exact_sizes, gt/ gives with_gt, splits/ the stems); drop them from layout_options")
            self._folder_reading = dict(reading, depth_scale=depth_scale, gt_scale=gt_scale, with_gt=self.has_gt,
                                        exact_sizes=not resize_rgb_to_depth)
            self.capture = FolderSource(root_path, **self._folder_reading)

    def _require_root(self, root: str | os.PathLike | None) -> Path:
        """A capture layout's root as its reader resolved it (a recording may be one file)."""
        return self.capture.root if self.capture is not None else super()._require_root(root)

    def _listed_stems(self, split: str) -> list[str] | None:
        """The stems ``splits/<split>.txt`` lists (``test`` falls back to ``val``), or None without
        split files (a share of the frames is held out), for ``predict`` and for capture layouts."""
        split_dir = self.root / "splits"
        if split == "predict" or self.capture.layout != "folder" or not (split_dir / "train.txt").is_file():
            return None
        path = split_dir / f"{split}.txt"
        if split == "test" and not path.is_file():
            path = split_dir / "val.txt"
        if not path.is_file():
            raise DataError(f"{path}: split file does not exist; {split_dir / 'train.txt'} exists, so "
                            "splits/ must also list the val stems (one per line)")
        return [line.strip() for line in path.read_text().splitlines() if line.strip()]

    def discover(self, split: Split) -> Discovery:
        stems = self._listed_stems(split)
        if stems is None:
            return split_capture(self.capture, split, self.val_fraction)
        source = FolderSource(self.root, stems=stems, **self._folder_reading)
        return Discovery(source, list(source.problems))
