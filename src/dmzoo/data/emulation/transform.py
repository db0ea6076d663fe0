""":class:`EmulateSensor`: sensor emulation as an Albumentations transform."""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from albumentations.core.transforms_interface import BasicTransform

from dmzoo.data.emulation.common import Emulator, check_rng, describe

class EmulateSensor(BasicTransform):
    """Albumentations transform that replaces a depth target by its emulated sensor version.

    It reads ``image`` (HxWx3 uint8) and the depth under ``source_key``, and writes the emulated
    depth under ``depth_key`` (and, if ``mask_key`` is set, its validity mask as HxW uint8 0/1),
    so that geometric transforms after it move RGB, depth, ground truth and mask jointly.
    Depth may be HxW or HxWx1 float32 metres; the output keeps that layout. Example, the
    paper's mode with the ground truth (or, without ground truth, the sensor depth) as target::

        transform = A.Compose(
            [EmulateSensor(build_emulator("felzenszwalb"), source_key="gt"), A.HorizontalFlip()],
            additional_targets={"depth": "mask", "gt": "mask"})
        out = transform(image=rgb, gt=gt, key=index, rng=seeded_rng(seed, index))

    Put it before anything that changes the image: segmentation should see the stored image,
    and a cache key must name one image (a changed image under a reused key is detected and
    recomputed, but then gets no speed-up).

    Args:
        emulator: any emulator (see :func:`build_emulator`).
        depth_key: data key that receives the emulated depth.
        source_key: data key of the depth to corrupt; defaults to ``depth_key``.
        mask_key: data key for the emulated validity mask, or None for none.
        key_field: data key holding the image's cache key (absent: no caching).
        rng_field: data key holding a ``numpy.random.Generator`` for this call, e.g.
            ``seeded_rng(seed, index)`` for a fixed evaluation corruption. Absent: the
            transform's own generator, which ``A.Compose(seed=...)`` seeds; reseed it per
            DataLoader worker (``set_random_seed``), or all workers draw the same stream.
    """

    def __init__(self, emulator: Emulator, depth_key: str = "depth", source_key: str | None = None,
                 mask_key: str | None = None, key_field: str = "key", rng_field: str = "rng") -> None:
        if not callable(emulator):
            raise ValueError(f"EmulateSensor: emulator must be an emulator callable (see "
                             f"build_emulator), got {describe(emulator)}")
        for name, value in (("depth_key", depth_key), ("key_field", key_field),
                            ("rng_field", rng_field), ("source_key", source_key or depth_key),
                            ("mask_key", mask_key or "mask")):
            if not isinstance(value, str) or not value:
                raise ValueError(f"EmulateSensor: {name} must be a non-empty string, got {value!r}")
        self.emulator = emulator
        self.depth_key = depth_key
        self.source_key = source_key or depth_key
        self.mask_key = mask_key
        self.key_field = key_field
        self.rng_field = rng_field
        super().__init__(p=1.0)

    @property
    def targets(self) -> dict[str, Callable[..., Any]]:
        # The emulation leaves the image and the other targets as they are.
        return {"image": self._unchanged, "mask": self._unchanged}

    @staticmethod
    def _unchanged(array: np.ndarray, **params: Any) -> np.ndarray:
        return array

    @property
    def targets_as_params(self) -> list[str]:
        return ["image", self.source_key]

    @property
    def available_keys(self) -> set[str]:
        # Declared so that A.Compose(strict=True) accepts the key and rng fields.
        return super().available_keys | {self.key_field, self.rng_field, self.depth_key}

    def get_params_dependent_on_data(self, params: dict[str, Any], data: dict[str, Any]) -> dict[str, Any]:
        source = data[self.source_key]
        if isinstance(source, np.ndarray) and source.ndim == 3 and source.shape[2] == 1:
            emulated = self._emulate(data, source[..., 0])[..., None]
        else:
            emulated = self._emulate(data, source)
        return {"emulated_depth": emulated}

    def _emulate(self, data: dict[str, Any], depth: np.ndarray) -> np.ndarray:
        rng = data.get(self.rng_field)
        if rng is None:
            rng = self.random_generator
        check_rng(rng)
        return self.emulator(data["image"], depth, rng, data.get(self.key_field))

    def apply_with_params(self, params: dict[str, Any], *args: Any, **kwargs: Any) -> dict[str, Any]:
        result = super().apply_with_params(params, *args, **kwargs)
        emulated = params["emulated_depth"]
        result[self.depth_key] = emulated
        if self.mask_key is not None:
            mask = emulated[..., 0] if emulated.ndim == 3 else emulated
            result[self.mask_key] = (mask > 0).astype(np.uint8)
        return result

    def get_transform_init_args_names(self) -> tuple[str, ...]:
        return ("emulator", "depth_key", "source_key", "mask_key", "key_field", "rng_field")
