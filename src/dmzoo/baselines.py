"""Classical depth completion baselines, to put a learned model's numbers in context."""
from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage


def nearest_fill(depth: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """Fill every missing pixel (depth <= 0) with the depth of the nearest valid pixel.

    Works on an (H, W) array or an (N, 1, H, W) tensor (each image filled on its own); an image
    with no valid pixel stays zero. Returns the same type as the input.
    """
    if isinstance(depth, torch.Tensor):
        filled = np.stack([nearest_fill(d[0].detach().cpu().numpy())[None] for d in depth])
        return torch.from_numpy(filled).to(depth)
    depth = np.asarray(depth)
    missing = ~(depth > 0)
    if not missing.any() or missing.all():
        return depth.copy()
    _, (iy, ix) = ndimage.distance_transform_edt(missing, return_indices=True)
    return depth[iy, ix]
