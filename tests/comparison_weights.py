"""A deterministic rule that fills an official state dict from its keys and shapes alone.

The comparison models' reference fixtures (``data/comparison_reference``) store no weights: the
script that ran the official code and the test that checks dmzoo's port both fill the same state
dict by this rule, so a fixture holds only key names, shapes, inputs and outputs.
"""
from __future__ import annotations

import math
import zlib
from collections.abc import Mapping, Sequence

import torch


def rule_tensor(key: str, shape: Sequence[int], gain: float = 1.0) -> torch.Tensor:
    """The tensor of ``key``: seeded by the key's CRC32, so independent of the other keys' order.

    - ``running_var``: uniform in [0.5, 1.5); ``running_mean``: 0.1 x normal;
      ``num_batches_tracked``: 0 (int64);
    - other 1-D tensors ending in ``weight``: 1 + 0.1 x normal (batch-norm scales); other 1-D
      tensors: 0.05 x normal (biases);
    - tensors of 2 or more dimensions: uniform in ``gain * [-sqrt(3 / fan_in), sqrt(3 / fan_in))``,
      ``fan_in`` the product of all dimensions but the first (unit variance per output for unit
      inputs at ``gain`` 1).
    """
    shape = tuple(int(s) for s in shape)
    generator = torch.Generator().manual_seed(zlib.crc32(key.encode()))
    leaf = key.rsplit(".", 1)[-1]
    if leaf == "num_batches_tracked":
        return torch.zeros(shape, dtype=torch.int64)
    if leaf == "running_var":
        return 0.5 + torch.rand(shape, generator=generator)
    if leaf == "running_mean":
        return 0.1 * torch.randn(shape, generator=generator)
    if len(shape) <= 1:
        noise = torch.randn(shape, generator=generator)
        return 1.0 + 0.1 * noise if leaf.endswith("weight") else 0.05 * noise
    bound = gain * math.sqrt(3.0 / max(1, math.prod(shape[1:])))
    return (torch.rand(shape, generator=generator) * 2 - 1) * bound


def rule_state_dict(keys_and_shapes: Mapping[str, Sequence[int]], gain: float = 1.0) -> dict[str, torch.Tensor]:
    """Every key of ``keys_and_shapes`` filled by :func:`rule_tensor`."""
    return {key: rule_tensor(key, shape, gain) for key, shape in keys_and_shapes.items()}
