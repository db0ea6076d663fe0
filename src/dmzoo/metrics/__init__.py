"""Evaluation metrics that reproduce the published protocols of the paper's tables.

- :class:`IndoorDepthMetrics`: Huang et al.'s official Matterport3D evaluation (also used for
  ScanNet and NYUv2), pooled over the images.
- :class:`KittiDepthMetrics`: the KITTI depth-completion devkit, per image then averaged.
- :mod:`dmzoo.metrics.functional`: the same protocols as functions of one batch.
"""

from __future__ import annotations

from typing import Any

from torchmetrics import Metric

from dmzoo.metrics import functional
from dmzoo.metrics.indoor import IndoorDepthMetrics
from dmzoo.metrics.kitti import KittiDepthMetrics

__all__ = [
    "METRIC_KINDS",
    "IndoorDepthMetrics",
    "KittiDepthMetrics",
    "build_metrics",
    "functional",
]

#: Protocol names accepted by :func:`build_metrics`.
METRIC_KINDS: dict[str, type[Metric]] = {"indoor": IndoorDepthMetrics, "kitti": KittiDepthMetrics}


def build_metrics(kind: str, **kwargs: Any) -> Metric:
    """The metric of protocol ``kind`` ("indoor" or "kitti"); ``kwargs`` go to its constructor."""
    if kind not in METRIC_KINDS:
        raise ValueError(f"unknown metrics kind {kind!r}; choose one of {sorted(METRIC_KINDS)}")
    return METRIC_KINDS[kind](**kwargs)
