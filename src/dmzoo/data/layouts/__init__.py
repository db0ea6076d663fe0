"""Capture layouts: readers for the folders that RGB-D recorders and datasets write.

Each layout is a :class:`~dmzoo.data.layouts.base.CaptureSource` (a frame source with lazy
indexing, ``stride``, ``confidence_threshold``, ``grid`` and ``image_size``) that also reads its
own intrinsics. The names are those of ``RGBDFolderDataModule(layout=...)``,
``dmzoo predict --layout`` and ``dmzoo verify-data``:

=================  ===================================================  =====================
layout             what                                                 confidence_threshold
=================  ===================================================  =====================
``folder``         your own rgb/ + depth/ files with matching stems      none in the data
``tum``            TUM RGB-D sequence (rgb.txt / depth.txt, depth/5000)  none in the data
``redwood``        Open3D / Redwood: color/, depth/ mm, JSON intrinsics  none in the data
``stray``          Stray Scanner: rgb.mp4, depth/ mm, confidence/        1 (drops low)
``arkitscenes``    ARKitScenes lowres_wide/, lowres_depth/, confidence/  1 (drops low)
``scannet_sens``   ScanNet .sens files read directly                     none in the data
``rosbag``         ROS 1 .bag, ROS 2 .db3 / .mcap image topics            none in the data
``realsense``      Intel RealSense SDK .bag (ROS 1), rs.align to colour  none in the data
``azure_kinect``   Azure Kinect, Orbbec Femto: k4arecorder's .mkv file   none in the data
=================  ===================================================  =====================

One-file recordings (``realsense``, ``rosbag``, ``azure_kinect``) take the file itself as the root, or a folder holding it.
"""
from __future__ import annotations

import os
from typing import Any

from dmzoo.data.datamodule import holdout_indices
from dmzoo.data.layouts.arkitscenes import ArkitScenesSource
from dmzoo.data.layouts.azure_kinect import AzureKinectSource
from dmzoo.data.layouts.base import CaptureFrame, CaptureSource, CaptureSubset
from dmzoo.data.layouts.folder import FolderSource
from dmzoo.data.layouts.realsense import RealSenseSource
from dmzoo.data.layouts.redwood import RedwoodSource
from dmzoo.data.layouts.rosbag import RosbagSource
from dmzoo.data.layouts.scannet_sens import ScanNetSensSource
from dmzoo.data.layouts.stray import StraySource
from dmzoo.data.layouts.tum import TumSource
from dmzoo.data.sources import Discovery

__all__ = ["LAYOUTS", "CaptureFrame", "CaptureSource", "open_capture", "split_capture"]

LAYOUTS: dict[str, type[CaptureSource]] = {
    source.layout: source for source in (FolderSource, TumSource, RedwoodSource, StraySource, ArkitScenesSource,
                                         ScanNetSensSource, RealSenseSource, RosbagSource, AzureKinectSource)
}


def open_capture(layout: str, root: str | os.PathLike, **options: Any) -> CaptureSource:
    """The reader of ``layout`` on ``root``; ``options`` are its keyword arguments."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown capture layout {layout!r}; choose one of {', '.join(map(repr, LAYOUTS))}")
    return LAYOUTS[layout](root, **options)


def split_capture(source: CaptureSource, split: str, val_fraction: float) -> Discovery:
    """One split of a capture: ``val_fraction`` of its frames, evenly spread, for val and test;
    the others for train; every frame for predict."""
    held = set(holdout_indices(len(source), val_fraction))
    indices = [i for i in range(len(source)) if split == "predict" or (i in held) != (split == "train")]
    return Discovery(CaptureSubset(source, indices), list(source.problems))
