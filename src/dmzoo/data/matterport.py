"""Matterport3D depth completion (Zhang & Funkhouser 2018 renderings) as a DataModule.

Layouts read (per house folder under ``root``):

Huang et al. 2019 (the resized release, 256x320)::

    <house>/undistorted_color_images/resize_<uuid>_i<c>_<y>.jpg   colour
    <house>/undistorted_depth_images/resize_<uuid>_d<c>_<y>.png   raw sensor depth
    <house>/render_depth/resize_<uuid>_d<c>_<y>_mesh_depth.png    rendered ground truth

With ``guidance=True`` (Huang et al.'s network, ``huang2019``) each frame also reads the
normals and occlusion boundary that Zhang & Funkhouser's networks estimated, as the release
stores them beside the depth (8-bit RGB PNGs)::

    <house>/estimate_normal/resize_<uuid>_d<c>_<y>_normal_est.png
    <house>/estimate_boundary/resize_<uuid>_d<c>_<y>_bound_est.png

into the batch as ``normals`` (3 x H x W) and ``boundary`` (1 x H x W), normalised as the
official loader does (:func:`~dmzoo.models.comparison.huang.normals_from_png`,
:func:`~dmzoo.models.comparison.huang.boundary_from_png`).

Zhang's original layout (full-resolution frames, resized here to ``image_size``)::

    <house>/undistorted_color_images/<uuid>_i<c>_<y>.jpg
    <house>/undistorted_depth_images/<uuid>_d<c>_<y>.png
    <house>/mesh_images/<uuid>_d<c>_<y>_mesh_depth.png

Depth PNGs are uint16, ``value / 4000`` = metres, 0 = no reading. The value 65535 is read as
16.38 m, as the authors' reader does (``invalid_value=65535`` makes it "no reading" instead). Split files list one frame per
line in the published format ``<house>/undistorted_color_images/<uuid>_i<c>_<y>.jpg`` (a
``resize_`` prefix is accepted too); the standard test list has 474 lines.
"""
from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Literal

from dmzoo.data.augment import AugmentationConfig
from dmzoo.data.datamodule import DepthDataModule, Split
from dmzoo.data.io import DataError, read_depth_png, read_rgb, require_file, resize_rgb
from dmzoo.data.registry import register_datamodule
from dmzoo.data.sources import Discovery, PairedFileSource, PairedFrame, Problem, RawSample
from dmzoo.models.comparison.huang import boundary_from_png, normals_from_png

MATTERPORT_DEPTH_SCALE = 4000.0
"""Stored PNG value of one metre (0.25 mm units)."""

Layout = Literal["auto", "huang", "zhang"]

_SPLIT_LINE = re.compile(r"^(?P<house>[^/\s]+)/undistorted_color_images/(?:resize_)?"
                         r"(?P<uuid>[0-9A-Za-z]+)_i(?P<camera>\d+)_(?P<yaw>\d+)\.(?:jpg|jpeg|png)$")
SPLIT_LINE_FORMAT = "<house>/undistorted_color_images/<uuid>_i<camera>_<yaw>.jpg"


@dataclass(frozen=True)
class MatterportFrame:
    """One listed frame: house id, panorama uuid, camera index and yaw index."""

    house: str
    uuid: str
    camera: str
    yaw: str

    @property
    def name(self) -> str:
        return f"{self.house}/{self.uuid}_d{self.camera}_{self.yaw}"


def parse_split_file(path: str | os.PathLike) -> list[MatterportFrame]:
    """Read a split list in the published line format; raises naming the file and line."""
    path = require_file(path, "Matterport3D split file",
                        "pass train_list/val_list/test_list or put the lists in <root>/splits/")
    frames: list[MatterportFrame] = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        match = _SPLIT_LINE.match(line)
        if match is None:
            raise DataError(f"{path}:{number}: expected a line like '{SPLIT_LINE_FORMAT}', got {line!r}")
        frames.append(MatterportFrame(**match.groupdict()))
    return frames


@register_datamodule("matterport")
class MatterportDataModule(DepthDataModule):
    """Matterport3D in Huang et al.'s or Zhang's layout, at 256x320 (H x W).

    Args:
        root: the folder holding the house folders.
        layout: ``"huang"``, ``"zhang"`` or ``"auto"`` (per house: ``render_depth/`` means Huang,
            ``mesh_images/`` means Zhang).
        train_list, val_list, test_list: split files; default ``<root>/splits/{split}.txt``.
            When no val list is given and ``<root>/splits/val.txt`` does not exist, validation
            uses the test list (Huang et al. published only train and test lists).
        image_size: working (height, width); frames of another size are resized (colour by area
            averaging, depth by nearest neighbour).
        input_mode: default ``"sensor"`` (real raw depth in, rendered depth as target).
        invalid_value: the stored value that means "no reading" besides 0; None (default) reads
            65535 as 16.38 m like every other value, as the authors' reader does, so the
            published numbers count such pixels. 65535 drops them from input and ground truth.
        augment: training augmentation; off by default, as in the paper and the authors' runs.
        guidance: also read Huang et al.'s normals and boundary estimates into the batch (see
            the module docstring); needs Huang's layout, and no augmentation (flips would have
            to mirror the normals). Maps of another size than ``image_size`` are resized by area
            averaging, like the colour.
        **kwargs: the shared options of :class:`~dmzoo.data.datamodule.DepthDataModule`.
    """

    dataset_name = "Matterport3D"
    metric_kind = "indoor"

    def __init__(self, root: str | os.PathLike, *, layout: Layout = "auto",
                 train_list: str | os.PathLike | None = None, val_list: str | os.PathLike | None = None,
                 test_list: str | os.PathLike | None = None, image_size: tuple[int, int] = (256, 320),
                 input_mode: str = "sensor", invalid_value: int | None = None,
                 augment: bool | AugmentationConfig | Mapping[str, Any] = False, guidance: bool = False,
                 **kwargs: Any) -> None:
        super().__init__(root, input_mode=input_mode, augment=augment, **kwargs)
        self.guidance = bool(guidance)
        if self.guidance and layout == "zhang":
            raise ValueError("guidance=True reads the normals and boundaries of Huang et al.'s release, which "
                             "Zhang's layout does not have; use layout='huang' (or 'auto'), or guidance=False")
        if self.guidance and self.augmentation is not None:
            raise ValueError("guidance=True cannot be augmented: a flip would have to mirror the normals; "
                             "pass augment=False (the paper trains without augmentation)")
        self.invalid_value = None if invalid_value is None else int(invalid_value)
        if layout not in ("auto", "huang", "zhang"):
            raise ValueError(f"layout must be 'auto', 'huang' or 'zhang', got {layout!r}")
        self.layout = layout
        self.image_size = (int(image_size[0]), int(image_size[1]))
        splits_dir = self.root / "splits"
        self.split_lists: dict[str, Path] = {
            "train": Path(train_list) if train_list else splits_dir / "train.txt",
            "test": Path(test_list) if test_list else splits_dir / "test.txt",
        }
        if val_list:
            self.split_lists["val"] = Path(val_list)
        else:
            default_val = splits_dir / "val.txt"
            self.split_lists["val"] = default_val if default_val.is_file() else self.split_lists["test"]
        self.split_lists["predict"] = self.split_lists["test"]
        self._check_modes_possible(has_sensor=True, has_gt=True)

    def _house_layout(self, house_dir: Path) -> str | None:
        if self.layout != "auto":
            return self.layout
        if (house_dir / "render_depth").is_dir():
            return "huang"
        if (house_dir / "mesh_images").is_dir():
            return "zhang"
        return None

    def discover(self, split: Split) -> Discovery:
        frames = parse_split_file(self.split_lists[split])
        layouts: dict[str, str | None] = {}
        found: list[PairedFrame] = []
        problems: list[Problem] = []
        for frame in frames:
            house_dir = self.root / frame.house
            if frame.house not in layouts:
                if not house_dir.is_dir():
                    layouts[frame.house] = None
                    problems.append(Problem(os.fspath(house_dir), "house folder listed in "
                                            f"{self.split_lists[split]} does not exist"))
                    continue
                layouts[frame.house] = self._house_layout(house_dir)
                if layouts[frame.house] is None:
                    problems.append(Problem(os.fspath(house_dir), "house has neither render_depth/ (Huang "
                                            "layout) nor mesh_images/ (Zhang layout) ground truth"))
            layout = layouts[frame.house]
            if layout is None:
                continue
            prefix, gt_dir = ("resize_", "render_depth") if layout == "huang" else ("", "mesh_images")
            stem = f"{frame.uuid}_d{frame.camera}_{frame.yaw}"
            paths = PairedFrame(
                name=frame.name,
                rgb=house_dir / "undistorted_color_images" / f"{prefix}{frame.uuid}_i{frame.camera}_{frame.yaw}.jpg",
                sensor=house_dir / "undistorted_depth_images" / f"{prefix}{stem}.png",
                gt=house_dir / gt_dir / f"{prefix}{stem}_mesh_depth.png", exact=layout == "huang")
            if self.guidance and layout != "huang":
                problems.append(Problem(os.fspath(paths.gt), "guidance=True needs Huang et al.'s layout "
                                        "(render_depth/, estimate_normal/, estimate_boundary/); this frame is "
                                        "in Zhang's; pass guidance=False"))
                continue
            if self.guidance:
                paths = GuidedFrame(**vars(paths),
                                    normals=house_dir / "estimate_normal" / f"{prefix}{stem}_normal_est.png",
                                    boundary=house_dir / "estimate_boundary" / f"{prefix}{stem}_bound_est.png")
            missing = _missing(paths)
            problems.extend(missing)
            if not missing:
                found.append(paths)
        # /4000 PNGs (65535 kept unless invalid_value says otherwise) resized to the working size;
        # Huang's layout stores every map at one size.
        source_class = GuidedFileSource if self.guidance else PairedFileSource
        source = source_class(found, has_gt=True, depth_scale=MATTERPORT_DEPTH_SCALE,
                              gt_scale=MATTERPORT_DEPTH_SCALE,
                              read_depth=partial(read_depth_png, invalid_value=self.invalid_value),
                              image_size=self.image_size, gt_beside="rgb")
        return Discovery(source, problems)


@dataclass(frozen=True)
class GuidedFrame(PairedFrame):
    """A frame of Huang et al.'s release with its normals and boundary estimate PNGs."""

    normals: Path | None = None
    boundary: Path | None = None


class GuidedFileSource(PairedFileSource):
    """:class:`PairedFileSource` that also reads each frame's normals and boundary estimates
    into ``RawSample.extra`` (``normals`` 3 x H x W, ``boundary`` 1 x H x W, normalised), each
    resized to the working size as the official loader resizes every map."""

    def load(self, index: int) -> RawSample:
        raw = super().load(index)
        frame = self.frames[index]
        for key, path, convert in (("normals", frame.normals, normals_from_png),
                                   ("boundary", frame.boundary, boundary_from_png)):
            raw.extra[key] = convert(self._to_grid(read_rgb(path), raw.rgb.shape[:2], resize_rgb)).numpy()
        return raw


def _missing(paths: PairedFrame) -> list[Problem]:
    problems = []
    if not paths.rgb.is_file():
        problems.append(Problem(os.fspath(paths.rgb), "colour image listed in the split is missing"))
    if not paths.sensor.is_file():
        problems.append(Problem(os.fspath(paths.sensor), f"sensor depth is missing for colour image {paths.rgb}"))
    if not paths.gt.is_file():
        problems.append(Problem(os.fspath(paths.gt), f"ground-truth depth is missing for colour image {paths.rgb}"))
    if isinstance(paths, GuidedFrame):
        for what, path in (("normals", paths.normals), ("boundary", paths.boundary)):
            if not path.is_file():
                problems.append(Problem(os.fspath(path), f"{what} estimate (Huang et al.'s release) is missing for "
                                        f"colour image {paths.rgb}; add the file, or pass guidance=False"))
    return problems
