"""Depth maps as colour images: what the writers share (``dmzoo.inference.write_color_png``'s
``*_color.png`` and :mod:`dmzoo.callbacks`' validation panels). matplotlib loads on first use."""
from __future__ import annotations

import numpy as np

__all__ = ["colourise"]


def colourise(values: np.ndarray, vmin: float, vmax: float, cmap: str) -> np.ndarray:
    """Map an (H, W) float array to (H, W, 3) uint8 with a matplotlib colour map; NaN -> black."""
    from matplotlib import colormaps

    scaled = (values - vmin) / max(vmax - vmin, 1e-12)
    rgba = colormaps[cmap](np.clip(np.nan_to_num(scaled, nan=0.0), 0.0, 1.0))
    rgb = (rgba[..., :3] * 255.0 + 0.5).astype(np.uint8)
    rgb[~np.isfinite(values)] = 0
    return rgb
