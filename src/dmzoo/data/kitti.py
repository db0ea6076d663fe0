"""KITTI depth completion (Uhrig et al. 2017) as a DataModule.

Layout read under ``root`` (the depth-completion download) and ``raw_root`` (KITTI raw)::

    root/{train,val}/<drive>_sync/proj_depth/velodyne_raw/image_0{2,3}/<10-digit>.png
    root/{train,val}/<drive>_sync/proj_depth/groundtruth/image_0{2,3}/<10-digit>.png
    raw_root/<date>/<drive>_sync/image_0{2,3}/data/<10-digit>.png            colour
    root/depth_selection/val_selection_cropped/{image,velodyne_raw,groundtruth_depth,intrinsics}/
    root/depth_selection/test_depth_completion_anonymous/{image,velodyne_raw,intrinsics}/

(``val_selection_cropped`` and ``test_depth_completion_anonymous`` directly under ``root`` are
accepted too.) Depth PNGs are uint16, ``value / 256`` = metres, 0 = invalid. ``<date>`` is the
first 10 characters of the drive name (``2011_09_26``).

Training: 256x1216 crops from the bottom of the frame (the top has no LiDAR points; columns
drawn at random) and horizontal flips, as in the paper. Evaluation: full frames by default
(``eval_crop=(256, 1216)`` reproduces the paper's cropped testing).
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Literal

from dmzoo.data.augment import FLIP_ONLY, AugmentationConfig
from dmzoo.data.datamodule import DepthDataModule, Split
from dmzoo.data.io import read_depth_png, require_dir
from dmzoo.data.registry import register_datamodule
from dmzoo.data.sources import Discovery, PairedFileSource, PairedFrame, Problem

KITTI_DEPTH_SCALE = 256.0
"""Stored PNG value of one metre."""
PAPER_TRAIN_CROP = (256, 1216)
CAMERAS = ("image_02", "image_03")

_SELECTION_IMAGE = re.compile(r"^(?P<drive>.+_sync)_image_(?P<frame>\d{10})_(?P<camera>image_0[23])\.png$")


def kitti_source(frames: list[PairedFrame], *, has_gt: bool) -> PairedFileSource:
    """KITTI colour and /256 depth PNGs; colour and depth must be the same size."""
    return PairedFileSource(frames, has_gt=has_gt, depth_scale=KITTI_DEPTH_SCALE, gt_scale=KITTI_DEPTH_SCALE,
                            read_depth=read_depth_png, gt_beside="rgb")


@register_datamodule("kitti")
class KittiDepthCompletionDataModule(DepthDataModule):
    """KITTI depth completion: drives, the 1000-frame validation selection and the test set.

    Splits: ``train`` = the ``train/`` drives; ``val`` = ``val_selection_cropped`` (1000 frames,
    352x1216) or, with ``val_set="drives"``, every frame of the ``val/`` drives; ``test`` =
    ``val_selection_cropped`` (KITTI withholds the test ground truth) or, with
    ``test_set="anonymous"``, the anonymous test set (``gt`` all zeros); ``predict`` = the
    anonymous test set, for leaderboard submissions.

    Args:
        root: the depth-completion folder (``train/``, ``val/``, ``depth_selection/``).
        raw_root: KITTI raw folder with the ``<date>/<drive>_sync/image_0x/data`` colour frames;
            default ``root``.
        cameras: which cameras of the drives to use.
        val_set: ``"selection"`` or ``"drives"``.  test_set: ``"selection"`` or ``"anonymous"``.
        train_crop: default (256, 1216) from the bottom.  eval_crop: default None (full frames).
        augment: default horizontal flip only (the paper).
        input_mode: default ``"sensor"`` (LiDAR in, accumulated ground truth as target).
        **kwargs: shared options of :class:`~dmzoo.data.datamodule.DepthDataModule`.
    """

    dataset_name = "KITTI depth completion"
    metric_kind = "kitti"

    def __init__(self, root: str | os.PathLike, raw_root: str | os.PathLike | None = None, *,
                 cameras: tuple[str, ...] = CAMERAS, val_set: Literal["selection", "drives"] = "selection",
                 test_set: Literal["selection", "anonymous"] = "selection",
                 train_crop: tuple[int, int] | None = PAPER_TRAIN_CROP, eval_crop: tuple[int, int] | None = None,
                 augment: bool | AugmentationConfig = FLIP_ONLY, crop_anchor: str = "bottom",
                 input_mode: str = "sensor", **kwargs: Any) -> None:
        super().__init__(root, input_mode=input_mode, train_crop=train_crop, eval_crop=eval_crop,
                         augment=augment, crop_anchor=crop_anchor, **kwargs)
        self.raw_root = require_dir(raw_root, "KITTI raw root", "pass the folder holding the "
                                    "<date>/<drive>_sync colour frames") if raw_root else self.root
        bad = [camera for camera in cameras if camera not in CAMERAS]
        if bad or not cameras:
            raise ValueError(f"cameras must be a non-empty subset of {CAMERAS}, got {cameras!r}")
        if val_set not in ("selection", "drives"):
            raise ValueError(f"val_set must be 'selection' or 'drives', got {val_set!r}")
        if test_set not in ("selection", "anonymous"):
            raise ValueError(f"test_set must be 'selection' or 'anonymous', got {test_set!r}")
        self.cameras = tuple(cameras)
        self.val_set = val_set
        self.test_set = test_set
        self._check_modes_possible(has_sensor=True, has_gt=True)

    def _selection_dir(self, name: str) -> Path:
        nested = self.root / "depth_selection" / name
        return nested if nested.is_dir() else self.root / name

    def _source_of(self, split: str) -> str:
        if split == "train":
            return "train"
        if split == "val":
            return "val_drives" if self.val_set == "drives" else "selection"
        if split == "test":
            return "anonymous" if self.test_set == "anonymous" else "selection"
        return "anonymous"

    def requires_gt(self, split: str) -> bool:
        return self._source_of(split) != "anonymous"

    @property
    def splits(self) -> tuple[str, ...]:
        names = ["train", "val", "test"]
        if self._selection_dir("test_depth_completion_anonymous").is_dir() and self.test_set != "anonymous":
            names.append("predict")
        return tuple(names)

    def discover(self, split: Split) -> Discovery:
        source = self._source_of(split)
        if source in ("train", "val_drives"):
            return self._discover_drives("train" if source == "train" else "val")
        if source == "selection":
            return self._discover_selection()
        return self._discover_anonymous()

    def _discover_drives(self, folder: str) -> Discovery:
        split_dir = require_dir(self.root / folder, f"KITTI {folder} folder",
                                "extract data_depth_velodyne.zip and data_depth_annotated.zip into the root")
        frames: list[PairedFrame] = []
        problems: list[Problem] = []
        for drive_dir in sorted(p for p in split_dir.iterdir() if p.is_dir()):
            drive = drive_dir.name
            for camera in self.cameras:
                lidar_dir = drive_dir / "proj_depth" / "velodyne_raw" / camera
                if not lidar_dir.is_dir():
                    problems.append(Problem(os.fspath(lidar_dir), "drive has no velodyne_raw folder for this camera"))
                    continue
                for sensor in sorted(lidar_dir.glob("*.png")):
                    gt = drive_dir / "proj_depth" / "groundtruth" / camera / sensor.name
                    rgb = self.raw_root / drive[:10] / drive / camera / "data" / sensor.name
                    missing = [Problem(os.fspath(path), f"{what} is missing for LiDAR frame {sensor}")
                               for path, what in ((rgb, "colour image (KITTI raw)"), (gt, "ground truth"))
                               if not path.is_file()]
                    problems.extend(missing)
                    if not missing:
                        frames.append(PairedFrame(f"{folder}/{drive}/{camera}/{sensor.stem}", rgb, sensor, gt))
        return Discovery(kitti_source(frames, has_gt=True), problems)

    def _discover_selection(self) -> Discovery:
        base = require_dir(self._selection_dir("val_selection_cropped"), "KITTI val_selection_cropped folder",
                           "extract data_depth_selection.zip into the root")
        image_dir = require_dir(base / "image", "val_selection_cropped image folder")
        frames: list[PairedFrame] = []
        problems: list[Problem] = []
        for rgb in sorted(image_dir.glob("*.png")):
            match = _SELECTION_IMAGE.match(rgb.name)
            if match is None:
                problems.append(Problem(os.fspath(rgb), "name does not follow "
                                        "<drive>_sync_image_<10 digits>_image_0x.png"))
                continue
            drive, frame, camera = match.group("drive", "frame", "camera")
            sensor = base / "velodyne_raw" / f"{drive}_velodyne_raw_{frame}_{camera}.png"
            gt = base / "groundtruth_depth" / f"{drive}_groundtruth_depth_{frame}_{camera}.png"
            missing = [Problem(os.fspath(path), f"{what} is missing for colour image {rgb}")
                       for path, what in ((sensor, "LiDAR depth"), (gt, "ground truth")) if not path.is_file()]
            problems.extend(missing)
            if not missing:
                frames.append(PairedFrame(f"val_selection_cropped/{rgb.stem}", rgb, sensor, gt))
        return Discovery(kitti_source(frames, has_gt=True), problems)

    def _discover_anonymous(self) -> Discovery:
        base = require_dir(self._selection_dir("test_depth_completion_anonymous"),
                           "KITTI test_depth_completion_anonymous folder",
                           "extract data_depth_selection.zip into the root")
        image_dir = require_dir(base / "image", "test_depth_completion_anonymous image folder")
        frames, problems = [], []
        for rgb in sorted(image_dir.glob("*.png")):
            sensor = base / "velodyne_raw" / rgb.name
            if not sensor.is_file():
                problems.append(Problem(os.fspath(sensor), f"LiDAR depth is missing for colour image {rgb}"))
                continue
            frames.append(PairedFrame(f"test_depth_completion_anonymous/{rgb.stem}", rgb, sensor, None))
        return Discovery(kitti_source(frames, has_gt=False), problems)

