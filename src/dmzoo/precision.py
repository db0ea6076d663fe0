"""The fastest training precision that the machine runs natively.

bf16 autocast pays only where the hardware multiplies bf16: a CUDA GPU with bf16 support, or a
CPU with AMX or AVX512-BF16. Elsewhere it is emulated and slower than fp32, so fp32 is the
fallback.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

#: CPU feature flags (``/proc/cpuinfo``) that give native bf16 matrix arithmetic.
BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")


@lru_cache(maxsize=1)
def cpu_has_bf16(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether this CPU has AMX-BF16 or AVX512-BF16 (Linux; ``False`` where it cannot tell)."""
    try:
        flags = Path(cpuinfo).read_text().split()
    except OSError:
        return False
    return any(flag in flags for flag in BF16_CPU_FLAGS)


def default_precision(accelerator: str = "auto") -> str:
    """Lightning's ``precision`` for training: ``"bf16-mixed"`` where native, else ``"32-true"``.

    Args:
        accelerator: Lightning's accelerator choice; ``"auto"`` means a CUDA GPU if one is
            visible, else the CPU.
    """
    import torch

    use_cuda = accelerator in ("gpu", "cuda") or (accelerator == "auto" and torch.cuda.is_available())
    if use_cuda:
        return "bf16-mixed" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "32-true"
    return "bf16-mixed" if cpu_has_bf16() else "32-true"
