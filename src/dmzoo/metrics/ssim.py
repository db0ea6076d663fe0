"""SSIM as the indoor depth-completion protocol (Huang et al.) computes it.

The protocol's SSIM is the Wang et al. index with an 11x11 Gaussian window (sigma 1.5),
zero padding of 5 pixels, and the constants C1 = 0.01^2 and C2 = 0.03^2 applied to depth maps
in metres as they are (no data-range scaling). The map is averaged over every pixel of the
image, valid or not: the protocol zeroes both maps where the ground truth is missing, so those
pixels still enter the local statistics of their neighbours.

The Gaussian window is the outer product of a 1-D window, so the 2-D convolution is computed
as two 1-D passes (22 taps instead of 121), each a sum of shifted copies of the zero-padded
map, one map at a time so that the working set stays in the CPU caches. With zero padding
this is the same sum, term for term, as the 2-D convolution. The metrics run it in float64:
the local variance E[x^2] - E[x]^2 of depths of several metres cancels in float32 against
C2 = 9e-4 (on a smooth synthetic room, float32 moved single SSIM pixels by up to 0.02 and the
image mean by 1.6e-5), and on the CPU PyTorch's float64 convolution is several times slower
than these shifted in-place sums.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["SSIM_C1", "SSIM_C2", "SSIM_SIGMA", "SSIM_WINDOW_SIZE", "gaussian_window", "ssim_map"]

SSIM_WINDOW_SIZE = 11
SSIM_SIGMA = 1.5
SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def gaussian_window(
    window_size: int = SSIM_WINDOW_SIZE,
    sigma: float = SSIM_SIGMA,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """1-D Gaussian window of ``window_size`` taps centred on the middle tap, summing to 1."""
    if not isinstance(window_size, int) or window_size < 1 or window_size % 2 == 0:
        raise ValueError(
            f"window_size must be a positive odd integer so the window has a centre tap, "
            f"got {window_size!r}; use e.g. 11 (the protocol's value)"
        )
    if not math.isfinite(sigma) or sigma <= 0:
        raise ValueError(f"sigma must be a finite positive number of pixels, got {sigma!r}; use e.g. 1.5")
    offsets = torch.arange(window_size, dtype=torch.float64) - window_size // 2
    weights = torch.exp(-(offsets**2) / (2.0 * sigma**2))
    return (weights / weights.sum()).to(dtype=dtype, device=device)


def _gaussian_filter(image: Tensor, weights: list[float]) -> Tensor:
    """Separable zero-padded filtering of one (H,W) map with the 1-D ``weights``.

    One map at a time keeps the working set (a few MB in float64) in the CPU caches.
    """
    height, width = image.shape
    pad = len(weights) // 2
    padded = F.pad(image.unsqueeze(0), (pad, pad)).squeeze(0)
    rows = padded[:, 0:width] * weights[0]
    for tap, weight in enumerate(weights[1:], start=1):
        rows.add_(padded[:, tap : tap + width], alpha=weight)
    padded = F.pad(rows.unsqueeze(0), (0, 0, pad, pad)).squeeze(0)
    out = padded[0:height] * weights[0]
    for tap, weight in enumerate(weights[1:], start=1):
        out.add_(padded[tap : tap + height], alpha=weight)
    return out


def _ssim_image(x: Tensor, y: Tensor, weights: list[float], c1: float, c2: float) -> Tensor:
    """SSIM map of one pair of (H,W) maps, from four filtered maps instead of five.

    SSIM needs var_x + var_y and cov_xy only, and with s = x + y, d = x - y (W the filter):
    W(x^2) + W(y^2) = (W(s^2) + W(d^2)) / 2 and W(xy) = (W(s^2) - W(d^2)) / 4, exactly.
    """
    mu_x, mu_y = _gaussian_filter(x, weights), _gaussian_filter(y, weights)
    mean_ss, mean_dd = _gaussian_filter((x + y) ** 2, weights), _gaussian_filter((x - y) ** 2, weights)
    var_sum = (mean_ss + mean_dd) / 2 - mu_x * mu_x - mu_y * mu_y
    cov_xy = (mean_ss - mean_dd) / 4 - mu_x * mu_y
    numerator = (2.0 * mu_x * mu_y + c1) * (2.0 * cov_xy + c2)
    denominator = (mu_x * mu_x + mu_y * mu_y + c1) * (var_sum + c2)
    return numerator / denominator


def check_map_pair(pred: Tensor, other: Tensor, caller: str, other_name: str) -> None:
    """Raise ``ValueError`` unless ``pred`` and ``other`` are single-channel maps of one shape,
    (B,1,H,W) or (B,H,W)."""
    if pred.shape != other.shape:
        raise ValueError(f"{caller}: pred and {other_name} must have the same shape, got pred {tuple(pred.shape)} "
                         f"and {other_name} {tuple(other.shape)}; resize the prediction to the {other_name}'s size")
    if pred.ndim not in (3, 4) or (pred.ndim == 4 and pred.shape[1] != 1):
        raise ValueError(f"{caller}: expected single-channel maps of shape (B,1,H,W) or (B,H,W), got "
                         f"{tuple(pred.shape)}")


def ssim_map(
    pred: Tensor,
    target: Tensor,
    *,
    window_size: int = SSIM_WINDOW_SIZE,
    sigma: float = SSIM_SIGMA,
    c1: float = SSIM_C1,
    c2: float = SSIM_C2,
) -> Tensor:
    """Per-pixel SSIM of two single-channel maps, (B,1,H,W) or (B,H,W) -> same shape.

    Local means, variances and covariance come from the Gaussian window with zero padding of
    ``window_size // 2`` pixels, so the output has the input's size. Computed in the inputs'
    floating dtype (the metrics pass float64). The index is symmetric in its two arguments.
    """
    check_map_pair(pred, target, "ssim_map", "target")
    if not pred.is_floating_point() or pred.dtype != target.dtype:
        raise ValueError(
            f"ssim_map needs pred and target of one floating dtype, got {pred.dtype} and "
            f"{target.dtype}; cast both, e.g. with .double()"
        )
    x = pred.reshape(-1, *pred.shape[-2:])
    y = target.reshape(-1, *target.shape[-2:])
    weights = gaussian_window(window_size, sigma).tolist()
    if x.shape[0] == 0:
        return torch.empty_like(pred)
    maps = [_ssim_image(x[i], y[i], weights, c1, c2) for i in range(x.shape[0])]
    return torch.stack(maps).reshape(pred.shape)
