"""Row-wise argsort with a fast CPU path, shared by the pairwise L1 loss and median alignment.

On CPU, ``torch.argsort`` of a (8, 81920) float32 tensor took about 170-210 ms here (one
thread), NumPy's ``np.argsort`` (SIMD quicksort) about 40 ms for the same exact result; on other
devices ``torch.argsort`` is used. Only detached sort keys go through this function; the
values a loss differentiates are then gathered with ``torch.gather``, so autograd is unaffected.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from torch import Tensor

__all__ = ["SortBackend", "argsort_rows", "check_sort_backend"]

SortBackend = Literal["auto", "torch", "numpy"]
_BACKENDS = ("auto", "torch", "numpy")


def check_sort_backend(backend: str, owner: str) -> SortBackend:
    """Return ``backend`` if it is a known backend name, else raise ``ValueError`` for ``owner``."""
    if backend not in _BACKENDS:
        raise ValueError(f"{owner}: sort_backend must be one of {_BACKENDS}, got {backend!r}.")
    return backend  # type: ignore[return-value]


def argsort_rows(keys: Tensor, backend: SortBackend = "auto") -> Tensor:
    """Indices (int64) that sort each row of the 2-D tensor ``keys`` ascending (+inf last).

    ``backend="auto"`` uses NumPy for CPU tensors and ``torch.argsort`` elsewhere; "numpy"
    requires a CPU tensor. Ties may be ordered differently by the two backends.
    """
    if keys.requires_grad:
        raise ValueError("argsort_rows: sort keys must be detached (call .detach() first).")
    use_numpy = backend == "numpy" or (backend == "auto" and keys.device.type == "cpu")
    if not use_numpy:
        return torch.argsort(keys, dim=1)
    if keys.device.type != "cpu":
        raise ValueError(
            f"argsort_rows: sort_backend='numpy' needs a CPU tensor, got device {keys.device}; "
            f"use 'auto' or 'torch'."
        )
    return torch.from_numpy(np.argsort(keys.contiguous().numpy(), axis=1))
