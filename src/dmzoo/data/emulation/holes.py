"""Hole statistics: what a (real or emulated) sensor depth map's missing readings look like.

A hole is a connected component of missing pixels (depth 0). :func:`hole_statistics` measures
one map; :func:`compare_hole_maps` puts an emulated map next to a real one (for instance the
emulation of a frame's ground truth against the same frame's real sensor depth), which is how
an emulator's parameters can be matched to a sensor.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = ["compare_hole_maps", "hole_statistics"]


def _missing_mask(depth: np.ndarray, name: str) -> np.ndarray:
    if not (isinstance(depth, np.ndarray) and depth.ndim == 2
            and np.issubdtype(depth.dtype, np.floating)):
        got = (f"shape {depth.shape} and dtype {depth.dtype}" if isinstance(depth, np.ndarray)
               else type(depth).__name__)
        raise ValueError(f"{name} must be an HxW float depth array in metres (0 = missing), got "
                         f"{got}; drop a channel axis with depth[..., 0]")
    if not np.isfinite(depth).all():
        raise ValueError(f"{name} has NaN or inf values; store missing depth as 0")
    return depth <= 0


def _holes(missing: np.ndarray, connectivity: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-hole areas in pixels and whether each hole touches the image border."""
    if connectivity not in (1, 2):
        raise ValueError(f"connectivity must be 1 (4-neighbour) or 2 (8-neighbour), got "
                         f"{connectivity!r}")
    structure = ndimage.generate_binary_structure(2, connectivity)
    labels, count = ndimage.label(missing, structure=structure)
    areas = np.bincount(labels.ravel(), minlength=count + 1)[1:]
    border = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    touches_edge = np.zeros(count + 1, dtype=bool)
    touches_edge[border] = True
    return areas, touches_edge[1:]


def hole_statistics(depth: np.ndarray, connectivity: int = 1) -> dict[str, float]:
    """Measure the missing readings of one HxW depth map (metres, 0 = missing).

    Args:
        depth: the depth map.
        connectivity: 1 joins missing pixels that share an edge (default: diagonal speckle
            stays separate holes), 2 also joins diagonal neighbours.

    Returns a dict of plain floats:
        ``height``, ``width``: size in pixels;
        ``valid_fraction``: share of pixels with depth > 0;
        ``hole_count``: number of holes; ``holes_per_megapixel``: the same per 10^6 pixels;
        ``hole_area_p50_px``, ``hole_area_p90_px``, ``hole_area_max_px``: quantiles of the hole
        areas over holes, in pixels;
        ``hole_area_weighted_median_px``: the area of the hole that the median missing pixel
        lies in (small for speckle, large for a few big holes);
        ``isolated_missing_fraction``: share of missing pixels that are 1-pixel holes;
        ``edge_hole_fraction``: share of holes touching the image border;
        ``edge_missing_fraction``: share of missing pixels in holes touching the border.
    Statistics of an empty set (no hole) are 0.
    """
    return _statistics(_missing_mask(depth, "depth"), connectivity)[0]


def _statistics(missing: np.ndarray, connectivity: int) -> tuple[dict[str, float], np.ndarray]:
    """:func:`hole_statistics` of a missing-pixel mask, and the per-hole areas in pixels."""
    areas, touches_edge = _holes(missing, connectivity)
    pixels = missing.size
    missing_count = int(areas.sum())
    stats = {
        "height": float(missing.shape[0]),
        "width": float(missing.shape[1]),
        "valid_fraction": 1.0 - missing_count / pixels if pixels else 0.0,
        "hole_count": float(areas.size),
        "holes_per_megapixel": areas.size * 1e6 / pixels if pixels else 0.0,
        "hole_area_p50_px": 0.0,
        "hole_area_p90_px": 0.0,
        "hole_area_max_px": 0.0,
        "hole_area_weighted_median_px": 0.0,
        "isolated_missing_fraction": 0.0,
        "edge_hole_fraction": 0.0,
        "edge_missing_fraction": 0.0,
    }
    if areas.size:
        sorted_areas = np.sort(areas)
        cumulative = np.cumsum(sorted_areas)
        weighted_median = sorted_areas[np.searchsorted(cumulative, missing_count / 2.0)]
        stats.update({
            "hole_area_p50_px": float(np.quantile(areas, 0.5)),
            "hole_area_p90_px": float(np.quantile(areas, 0.9)),
            "hole_area_max_px": float(sorted_areas[-1]),
            "hole_area_weighted_median_px": float(weighted_median),
            "isolated_missing_fraction": float((areas == 1).sum() / missing_count),
            "edge_hole_fraction": float(touches_edge.mean()),
            "edge_missing_fraction": float(areas[touches_edge].sum() / missing_count),
        })
    return stats, areas


def _weighted_ks(values_a: np.ndarray, weights_a: np.ndarray,
                 values_b: np.ndarray, weights_b: np.ndarray) -> float:
    """Largest gap between two weighted empirical CDFs (1 if exactly one of them is empty)."""
    if values_a.size == 0 or values_b.size == 0:
        return 0.0 if values_a.size == values_b.size else 1.0
    grid = np.union1d(values_a, values_b)

    def cdf(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
        order = np.argsort(values)
        cumulative = np.r_[0.0, np.cumsum(weights[order], dtype=np.float64)] / weights.sum()
        return cumulative[np.searchsorted(values[order], grid, side="right")]

    return float(np.abs(cdf(values_a, weights_a) - cdf(values_b, weights_b)).max())


def compare_hole_maps(candidate: np.ndarray, reference: np.ndarray,
                      connectivity: int = 1) -> dict[str, float | None]:
    """Compare the holes of ``candidate`` (e.g. emulated) with ``reference`` (e.g. real sensor).

    Both are HxW depth maps in metres (0 = missing); their sizes may differ, except for
    ``missing_iou``. Returns:
        ``valid_fraction_difference``: candidate minus reference;
        ``holes_per_megapixel_ratio``: candidate over reference hole density (1 when neither
        has a hole, inf when only the candidate has);
        ``hole_area_ks``: Kolmogorov-Smirnov distance between the distributions of the hole
        area (as a fraction of the image, so resolutions may differ) that a missing pixel lies
        in: 0 = the same mix of speckle and large holes, 1 = disjoint;
        ``edge_missing_fraction_difference``: candidate minus reference;
        ``missing_iou``: intersection over union of the two missing masks when both maps have
        one size (one frame's emulation vs its real sensor), else None; 1 when neither misses
        anything.
    """
    missing_c = _missing_mask(candidate, "candidate")
    missing_r = _missing_mask(reference, "reference")
    stats_c, areas_c = _statistics(missing_c, connectivity)
    stats_r, areas_r = _statistics(missing_r, connectivity)
    density_c, density_r = stats_c["holes_per_megapixel"], stats_r["holes_per_megapixel"]
    if density_r > 0:
        density_ratio = density_c / density_r
    else:
        density_ratio = 1.0 if density_c == 0 else float("inf")
    missing_iou: float | None = None
    if missing_c.shape == missing_r.shape:
        union = int(np.logical_or(missing_c, missing_r).sum())
        intersection = int(np.logical_and(missing_c, missing_r).sum())
        missing_iou = intersection / union if union else 1.0
    return {
        "valid_fraction_difference": stats_c["valid_fraction"] - stats_r["valid_fraction"],
        "holes_per_megapixel_ratio": density_ratio,
        "hole_area_ks": _weighted_ks(areas_c / missing_c.size, areas_c.astype(np.float64),
                                     areas_r / missing_r.size, areas_r.astype(np.float64)),
        "edge_missing_fraction_difference": (stats_c["edge_missing_fraction"]
                                             - stats_r["edge_missing_fraction"]),
        "missing_iou": missing_iou,
    }
