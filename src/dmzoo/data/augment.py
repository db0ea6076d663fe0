"""Joint training augmentation of RGB, input depth and ground truth, and aligned crops.

Geometric transforms move the colour image and both depth maps together. Depth maps are warped
with nearest-neighbour interpolation (a depth value is never blended with a neighbour or with a
hole, so the validity mask ``depth > 0`` moves with the depth); pixels warped in from outside the
image become 0 (missing). Colour jitter changes the RGB image only.

The paper names no indoor augmentation (KITTI: horizontal flip only), so the defaults here are a
documented choice: horizontal flip and mild colour jitter, no rotation.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import albumentations as A
import cv2
import numpy as np

CropAnchor = Literal["bottom", "center", "random"]


@dataclass(frozen=True)
class AugmentationConfig:
    """Training augmentation settings.

    Attributes:
        hflip_p: probability of a horizontal flip.
        rotate_deg: maximum absolute in-plane rotation in degrees (0 = off).
        rotate_p: probability of a rotation when ``rotate_deg > 0``.
        brightness, contrast, saturation, hue: colour-jitter strengths (albumentations
            ``ColorJitter`` semantics: factors drawn from ``[1 - x, 1 + x]``, hue shift in
            ``[-hue, hue]`` of a full turn); all 0 disables jitter.
        color_p: probability of applying colour jitter.
    """

    hflip_p: float = 0.5
    rotate_deg: float = 0.0
    rotate_p: float = 0.5
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.0
    color_p: float = 0.8

    def __post_init__(self) -> None:
        for field in ("hflip_p", "rotate_p", "color_p"):
            value = getattr(self, field)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"AugmentationConfig.{field} must be a probability in [0, 1], "
                                 f"got {value}")
        for field in ("rotate_deg", "brightness", "contrast", "saturation", "hue"):
            if getattr(self, field) < 0:
                raise ValueError(f"AugmentationConfig.{field} must be >= 0, got {getattr(self, field)}")
        if self.hue > 0.5:
            raise ValueError(f"AugmentationConfig.hue must be <= 0.5 (half a turn), got {self.hue}")

    @property
    def has_color(self) -> bool:
        return self.color_p > 0 and any((self.brightness, self.contrast, self.saturation, self.hue))


FLIP_ONLY = AugmentationConfig(hflip_p=0.5, brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0,
                               color_p=0.0)
"""Horizontal flip and nothing else: the paper's KITTI augmentation."""


class JointAugmentation:
    """Apply one random draw of an :class:`AugmentationConfig` to RGB, depth and ground truth.

    Call with ``rgb`` (H, W, 3) uint8 and any number of named (H, W) float32 depth maps; returns the
    augmented arrays under the same names. Picklable, so it can live in DataLoader workers;
    :meth:`reseed` gives each worker its own stream.
    """

    def __init__(self, config: AugmentationConfig, seed: int | None = None) -> None:
        self.config = config
        transforms: list[A.BasicTransform] = []
        if config.hflip_p > 0:
            transforms.append(A.HorizontalFlip(p=config.hflip_p))
        if config.rotate_deg > 0 and config.rotate_p > 0:
            transforms.append(A.Affine(rotate=(-config.rotate_deg, config.rotate_deg),
                                       interpolation=cv2.INTER_LINEAR,
                                       mask_interpolation=cv2.INTER_NEAREST,
                                       border_mode=cv2.BORDER_CONSTANT, fill=0, fill_mask=0,
                                       p=config.rotate_p))
        if config.has_color:
            transforms.append(A.ColorJitter(brightness=config.brightness, contrast=config.contrast,
                                            saturation=config.saturation, hue=config.hue,
                                            p=config.color_p))
        self._depth_keys = ("depth", "gt")
        self._compose = A.Compose(transforms, additional_targets={k: "mask" for k in self._depth_keys},
                                  mask_interpolation=cv2.INTER_NEAREST, seed=seed)

    def reseed(self, seed: int) -> None:
        """Restart the random stream (each DataLoader worker calls this with its own seed)."""
        self._compose.set_random_seed(seed)

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, gt: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return augmented ``(rgb, depth, gt)``; shapes are unchanged."""
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"augmentation expects rgb as (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        for name, array in (("depth", depth), ("gt", gt)):
            if array.shape != rgb.shape[:2]:
                raise ValueError(f"augmentation expects {name} of shape {rgb.shape[:2]} like rgb, "
                                 f"got {array.shape}")
        out = self._compose(image=rgb, depth=depth, gt=gt)
        return (np.ascontiguousarray(out["image"]), np.ascontiguousarray(out["depth"], dtype=np.float32),
                np.ascontiguousarray(out["gt"], dtype=np.float32))


def crop_origin(shape: tuple[int, int], size: tuple[int, int], anchor: CropAnchor,
                rng: np.random.Generator | None) -> tuple[int, int]:
    """Top-left corner (row, col) of a ``size`` crop inside an image of ``shape`` (both H, W).

    ``"bottom"``: the last rows (KITTI, where the top of the frame has no LiDAR points), columns
    random when ``rng`` is given, else centred. ``"center"``: centred. ``"random"``: uniform
    position when ``rng`` is given, else centred.
    """
    height, width = shape
    crop_height, crop_width = size
    if crop_height > height or crop_width > width:
        raise ValueError(f"crop {crop_height}x{crop_width} is larger than the image {height}x{width}")
    free_rows, free_cols = height - crop_height, width - crop_width
    col = int(rng.integers(0, free_cols + 1)) if rng is not None and anchor != "center" else free_cols // 2
    if anchor == "bottom":
        row = free_rows
    elif anchor == "random" and rng is not None:
        row = int(rng.integers(0, free_rows + 1))
    elif anchor in ("center", "random"):
        row = free_rows // 2
    else:
        raise ValueError(f"crop anchor must be 'bottom', 'center' or 'random', got {anchor!r}")
    return row, col
