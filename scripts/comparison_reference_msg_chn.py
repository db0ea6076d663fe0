"""Make ``tests/data/comparison_reference/msg_chn.pt``: MSG-CHN's official code run on rule weights.

Usage: ``python scripts/comparison_reference_msg_chn.py /path/to/msg_chn_wacv20 [output.pt]``, with
a checkout of anglixjtu/msg_chn_wacv20 @ 6910894 (Apache-2.0 network file). It imports the
official ``network()`` (``workspace/exp_msg_chn/network_exp_msg_chn.py``) and ``MSELoss``
(``modules/losses.py``) at run time and runs them unmodified on CPU; only ``Tensor.cuda``, which
that loss calls, is made the identity here so that it runs without a GPU.

The weights follow ``tests/comparison_weights.py`` (so the fixture stores no state dict, only the
keys and shapes); the inputs are seeded. Stored: the keys and shapes, the gain, and per size the
inputs (RGB as uint8, the official network receiving ``uint8 / 255``; depth and ground truth in
metres, 0 = missing), every official output (eval mode, no grad) and the official loss terms and
epoch totals (the trainer's weights at 1-based epochs 1, 6, 11). The odd size ``61x83`` stores
the official outputs on the input padded as dmzoo's ComparisonNet pads it (bottom and right to
multiples of 16: RGB by edge replication, depth with 0), cropped back.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import torch
from torch.nn import functional as F

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from comparison_weights import rule_state_dict  # noqa: E402

#: Scale of the rule's uniform weights: MSG-CHN's outputs then stay within a few metres.
GAIN = 1.0
#: (name, batch, height, width, seed); the third is not a multiple of 16.
SIZES = (("96x128", 2, 96, 128, 1), ("64x80", 1, 64, 80, 2), ("61x83", 1, 61, 83, 3))
MULTIPLE = 16
#: The trainer's loss weights (output_d14, output_d12, output_d11) at the first epoch of each stage.
EPOCH_WEIGHTS = {"total_epoch_1": (1.0, 1.0, 1.0), "total_epoch_6": (0.1, 0.1, 1.0), "total_epoch_11": (0.0, 0.0, 1.0)}


def inputs(batch: int, height: int, width: int, seed: int) -> dict[str, torch.Tensor]:
    """Seeded RGB (uint8), sparse depth (1-8 m, about 30 % valid) and denser ground truth (about 85 %)."""
    generator = torch.Generator().manual_seed(seed)
    rgb = torch.randint(0, 256, (batch, 3, height, width), generator=generator, dtype=torch.uint8)
    scene = 1 + 7 * torch.rand(batch, 1, height, width, generator=generator)
    depth = torch.where(torch.rand(scene.shape, generator=generator) < 0.3, scene, 0.0)
    gt = torch.where(torch.rand(scene.shape, generator=generator) < 0.85,
                     scene + 0.1 * torch.randn(scene.shape, generator=generator), 0.0)
    return {"rgb": rgb, "depth": depth, "gt": gt}


def main(checkout: Path, output: Path) -> None:
    sys.path[:0] = [str(checkout / "workspace" / "exp_msg_chn"), str(checkout)]
    os.environ.setdefault("MPLBACKEND", "Agg")  # the network file imports matplotlib.pyplot
    torch.Tensor.cuda = lambda self, *args, **kwargs: self  # the official MSELoss moves its mask to CUDA
    from modules.losses import MSELoss
    from network_exp_msg_chn import network

    torch.manual_seed(0)
    net = network()
    keys = {key: tuple(value.shape) for key, value in net.state_dict().items()}
    net.load_state_dict(rule_state_dict(keys, gain=GAIN))
    net.eval()
    objective = MSELoss()
    fixture = {"meta": {"repo": "anglixjtu/msg_chn_wacv20", "commit": "6910894",
                        "file": "workspace/exp_msg_chn/network_exp_msg_chn.py", "torch": str(torch.__version__),
                        "param_count": sum(p.numel() for p in net.parameters()), "gain": GAIN},
               "keys": keys, "inputs": {}, "outputs": {}, "losses": {}}
    for name, batch, height, width, seed in SIZES:
        data = inputs(batch, height, width, seed)
        rgb, depth = data["rgb"].float() / 255, data["depth"]
        pad = (0, -width % MULTIPLE, 0, -height % MULTIPLE)
        with torch.no_grad():
            d11, d12, d14 = net(F.pad(depth, pad), F.pad(rgb, pad, mode="replicate"))
        outputs = {key: value[..., :height, :width] for key, value in
                   (("output_d11", d11), ("output_d12", d12), ("output_d14", d14))}
        terms = {key: float(objective(value, data["gt"])) for key, value in outputs.items()}
        for total, (w14, w12, w11) in EPOCH_WEIGHTS.items():
            terms[total] = w14 * terms["output_d14"] + w12 * terms["output_d12"] + w11 * terms["output_d11"]
        fixture["inputs"][name], fixture["outputs"][name], fixture["losses"][name] = data, outputs, terms
        print(name, {k: round(v, 4) for k, v in terms.items()},
              {k: (round(float(v.min()), 3), round(float(v.max()), 3)) for k, v in outputs.items()})
    output.parent.mkdir(parents=True, exist_ok=True)
    torch.save(fixture, output)
    print(f"wrote {output} ({output.stat().st_size / 1e3:.0f} kB)")


if __name__ == "__main__":
    if len(sys.argv) not in (2, 3):
        raise SystemExit("usage: python scripts/comparison_reference_msg_chn.py /path/to/msg_chn_wacv20 [output.pt]")
    main(Path(sys.argv[1]), Path(sys.argv[2]) if len(sys.argv) == 3 else
         ROOT / "tests" / "data" / "comparison_reference" / "msg_chn.pt")
