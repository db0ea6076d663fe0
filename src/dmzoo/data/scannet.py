"""ScanNet (SensReader exports + Zhang's rendered ground truth) and the paper's test subset.

Layout read under ``root`` (e.g. ScanNet's ``scans/`` folder)::

    <scene>/color/<frame>.jpg                  1296x968 colour (resized here to the depth grid)
    <scene>/depth/<frame>.png                  640x480 uint16 millimetres, 0 = no reading
    <scene>/mesh_images/<frame:09d>_mesh_depth.png   Zhang's rendering, value / 4000 = metres

``<scene>`` is ``sceneXXXX_YY``; SensReader writes unpadded frame numbers (``0.jpg``, ``1.jpg``),
zero-padded names are accepted too.

The paper's cross-dataset test protocol: 20 % of the scenes are held out; their frames are cut
into runs of 20 consecutive frames, and from each run the frame with the largest variance of the
Laplacian (the sharpest) and the frame with the largest colour-file size (the most detailed) are
kept. :func:`select_test_frames` does this deterministically; :func:`write_test_list` saves the
result once, so training runs need not re-read every frame.
"""
from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from dmzoo.data.augment import AugmentationConfig
from dmzoo.data.datamodule import DepthDataModule, Split, holdout_indices
from dmzoo.data.dataset import mode_uses_gt
from dmzoo.data.io import DataError, read_depth_png, read_rgb, require_dir, require_file
from dmzoo.data.registry import register_datamodule
from dmzoo.data.sources import Discovery, PairedFileSource, PairedFrame, Problem

SCANNET_DEPTH_SCALE = 1000.0
"""SensReader depth PNGs are millimetres."""
ZHANG_DEPTH_SCALE = 4000.0
"""Zhang's rendered ``mesh_images`` store 0.25 mm units."""

_SCENE = re.compile(r"^scene(?P<space>\d{4})_(?P<scan>\d{2})$")
_TEST_LINE = re.compile(r"^(?P<scene>scene\d{4}_\d{2})/(?P<frame>\d+)$")


def list_scenes(root: str | os.PathLike) -> list[str]:
    """Sorted scene folder names (``sceneXXXX_YY``) under ``root``."""
    root = require_dir(root, "ScanNet root", "pass the folder holding the sceneXXXX_YY folders")
    return sorted(entry.name for entry in root.iterdir() if entry.is_dir() and _SCENE.match(entry.name))


def split_scenes(scenes: Sequence[str], test_fraction: float = 0.2) -> tuple[list[str], list[str]]:
    """Split scenes into (train, test), holding out ``test_fraction`` of the spaces.

    All scans of one space (``scene0000_00``, ``scene0000_01``, ...) go to the same side, so a
    room never appears in both. Spaces are sorted by id and every ``1 / test_fraction``-th one is
    held out (see :func:`~dmzoo.data.datamodule.holdout_indices`): deterministic, spread over the id
    range. The paper says only "20 % of the scenes"; this rule is dmzoo's choice.
    """
    spaces = sorted({_SCENE.match(scene).group("space") for scene in scenes})  # type: ignore[union-attr]
    held = {spaces[i] for i in holdout_indices(len(spaces), test_fraction)}
    train = [s for s in scenes if _SCENE.match(s).group("space") not in held]  # type: ignore[union-attr]
    test = [s for s in scenes if _SCENE.match(s).group("space") in held]  # type: ignore[union-attr]
    return train, test


def scene_frames(scene_dir: Path) -> dict[int, Path]:
    """Frame number -> colour file for every ``color/<n>.jpg`` of a scene."""
    color_dir = scene_dir / "color"
    if not color_dir.is_dir():
        return {}
    frames = {}
    for entry in color_dir.iterdir():
        if entry.suffix.lower() == ".jpg" and entry.stem.isdigit():
            frames[int(entry.stem)] = entry
    return dict(sorted(frames.items()))


def laplacian_variance(rgb: np.ndarray) -> float:
    """Variance of the 3x3 Laplacian of the grey image: high = sharp (Pech-Pacheco et al. 2000)."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    return float(cv2.Laplacian(grey, cv2.CV_64F, ksize=1).var())


def select_test_frames(scene_dir: str | os.PathLike, run_length: int = 20) -> list[int]:
    """The paper's per-run selection for one scene; returns sorted frame numbers.

    Frames are sorted by number and cut into consecutive runs of ``run_length`` (the last run may
    be shorter). From each run the frame with the largest variance of the Laplacian of its
    colour image and the frame with the largest colour JPEG file size are kept (one frame when
    both are the same). Ties go to the earlier frame. Only frames with a depth map count.
    """
    if run_length < 1:
        raise ValueError(f"run_length must be >= 1, got {run_length}")
    scene_dir = Path(scene_dir)
    color = scene_frames(scene_dir)
    frames = [number for number, path in color.items() if (scene_dir / "depth" / f"{path.stem}.png").is_file()]
    selected: set[int] = set()
    for start in range(0, len(frames), run_length):
        run = frames[start:start + run_length]
        sharpness = [laplacian_variance(read_rgb(color[number])) for number in run]
        sizes = [color[number].stat().st_size for number in run]
        selected.add(run[int(np.argmax(sharpness))])
        selected.add(run[int(np.argmax(sizes))])
    return sorted(selected)


def write_test_list(root: str | os.PathLike, path: str | os.PathLike, *, test_fraction: float = 0.2,
                    run_length: int = 20) -> int:
    """Write the test subset as lines ``<scene>/<frame>`` to ``path``; returns the line count."""
    scenes = list_scenes(root)
    _, test_scenes = split_scenes(scenes, test_fraction)
    lines = [f"{scene}/{number}" for scene in test_scenes
             for number in select_test_frames(Path(root) / scene, run_length)]
    Path(path).write_text("".join(line + "\n" for line in lines))
    return len(lines)


def read_test_list(path: str | os.PathLike) -> list[tuple[str, int]]:
    """Parse a test list written by :func:`write_test_list`."""
    path = require_file(path, "ScanNet test list", "create it with dmzoo.data.scannet.write_test_list")
    entries = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        match = _TEST_LINE.match(line)
        if match is None:
            raise DataError(f"{path}:{number}: expected a line like 'scene0000_00/120', got {line!r}")
        entries.append((match.group("scene"), int(match.group("frame"))))
    return entries


@register_datamodule("scannet")
class ScanNetDataModule(DepthDataModule):
    """ScanNet SensReader exports with Zhang's rendered ground truth.

    Splits: the scenes are split 80/20 by :func:`split_scenes`. ``train`` = every
    ``train_frame_step``-th frame of the training scenes; ``test`` = the paper's subset of the
    held-out scenes (from ``test_list``, default ``<root>/splits/test_frames.txt`` when it exists,
    else selected on the fly by :func:`select_test_frames`, which reads every held-out frame once);
    ``val`` = the test subset (the paper only tests on ScanNet, training on Matterport3D).

    Args:
        root: the folder holding ``sceneXXXX_YY`` folders.
        test_fraction: share of spaces held out for testing (paper: 0.2).
        run_length: frames per run in the test selection (paper: 20).
        test_list: a file of ``<scene>/<frame>`` lines fixing the test subset.
        train_frame_step: keep every n-th training frame (consecutive frames are near-duplicates).
        image_size: (H, W) to resize to; None keeps the 480x640 depth grid. The paper's models
            work at 256x320 (4:5), which stretches ScanNet's 4:3 frames by 1.07 horizontally
            unless ``resize_mode="crop"``.
        resize_mode: ``"stretch"`` (default: the whole frame, resized) or ``"crop"`` (the
            centred 4:5 window, 480x600, resized undistorted); see
            :class:`~dmzoo.data.sources.PairedFileSource`.
        depth_scale: stored sensor units per metre (1000: millimetres).
        gt_scale: stored ground-truth units per metre (4000 for Zhang's renderings).
        input_mode: default ``"sensor"``; ``"emulate_from_sensor"`` needs no ``mesh_images``.
        augment: training augmentation; off by default, as in the paper.
        **kwargs: shared options of :class:`~dmzoo.data.datamodule.DepthDataModule`.
    """

    dataset_name = "ScanNet"
    metric_kind = "indoor"

    def __init__(self, root: str | os.PathLike, *, test_fraction: float = 0.2, run_length: int = 20,
                 test_list: str | os.PathLike | None = None, train_frame_step: int = 1,
                 image_size: tuple[int, int] | None = None, depth_scale: float = SCANNET_DEPTH_SCALE,
                 gt_scale: float = ZHANG_DEPTH_SCALE, input_mode: str = "sensor",
                 resize_mode: Literal["stretch", "crop"] = "stretch",
                 augment: bool | AugmentationConfig | Mapping[str, Any] = False, **kwargs: Any) -> None:
        super().__init__(root, input_mode=input_mode, augment=augment, **kwargs)
        if resize_mode not in ("stretch", "crop"):
            raise ValueError(f"resize_mode must be 'stretch' or 'crop', got {resize_mode!r}")
        self.resize_mode = resize_mode
        holdout_indices(0, test_fraction)  # validates the fraction
        if train_frame_step < 1 or run_length < 1:
            raise ValueError(f"train_frame_step and run_length must be >= 1, got {train_frame_step}, {run_length}")
        if depth_scale <= 0 or gt_scale <= 0:
            raise ValueError(f"depth_scale and gt_scale must be positive, got {depth_scale}, {gt_scale}")
        self.test_fraction = float(test_fraction)
        self.run_length = int(run_length)
        default_list = self.root / "splits" / "test_frames.txt"
        self.test_list = Path(test_list) if test_list else (default_list if default_list.is_file() else None)
        self.train_frame_step = int(train_frame_step)
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        self.depth_scale = float(depth_scale)
        self.gt_scale = float(gt_scale)
        self._test_frames: list[tuple[str, int]] | None = None
        self._check_modes_possible(has_sensor=True, has_gt=True)

    def _needs_gt(self, split: str) -> bool:
        return mode_uses_gt(self.mode_for(split))

    def _frames_of(self, split: str) -> list[tuple[str, int]]:
        scenes = list_scenes(self.root)
        if not scenes:
            raise DataError(f"{self.root}: no sceneXXXX_YY folders found; pass the folder of the "
                            "SensReader exports (e.g. ScanNet's scans/)")
        train_scenes, test_scenes = split_scenes(scenes, self.test_fraction)
        if split == "train":
            return [(scene, number) for scene in train_scenes
                    for number in list(scene_frames(self.root / scene))[::self.train_frame_step]]
        if self._test_frames is None:  # val, test and predict share the (costly) selection
            if self.test_list is not None:
                self._test_frames = read_test_list(self.test_list)
            else:
                self._test_frames = [(scene, number) for scene in test_scenes
                                     for number in select_test_frames(self.root / scene, self.run_length)]
        return self._test_frames

    def discover(self, split: Split) -> Discovery:
        needs_gt = self._needs_gt(split)
        frames: list[PairedFrame] = []
        problems: list[Problem] = []
        colour_files: dict[str, dict[int, Path]] = {}
        for scene, number in self._frames_of(split):
            scene_dir = self.root / scene
            if scene not in colour_files:
                colour_files[scene] = scene_frames(scene_dir)
            rgb = colour_files[scene].get(number)
            if rgb is None:
                problems.append(Problem(os.fspath(scene_dir / "color" / f"{number}.jpg"),
                                        "colour frame listed for the split is missing"))
                continue
            sensor = scene_dir / "depth" / f"{rgb.stem}.png"
            gt = scene_dir / "mesh_images" / f"{number:09d}_mesh_depth.png"
            missing = False
            if not sensor.is_file():
                problems.append(Problem(os.fspath(sensor), f"sensor depth is missing for colour image {rgb}"))
                missing = True
            if needs_gt and not gt.is_file():
                problems.append(Problem(os.fspath(gt), f"rendered ground truth is missing for colour image "
                                                       f"{rgb} (needed by input mode {self.mode_for(split)!r})"))
                missing = True
            if not missing:
                frames.append(PairedFrame(f"{scene}/{number}", rgb, sensor, gt if needs_gt else None))
        # Colour, mm depth and /4000 rendered ground truth, resized onto the depth grid.
        source = PairedFileSource(frames, has_gt=needs_gt, depth_scale=self.depth_scale, gt_scale=self.gt_scale,
                                  read_depth=read_depth_png, image_size=self.image_size, exact_rgb=False,
                                  exact_gt=False, resize_mode=self.resize_mode)
        return Discovery(source, problems)

    @property
    def splits(self) -> tuple[str, ...]:
        return ("train", "test")
