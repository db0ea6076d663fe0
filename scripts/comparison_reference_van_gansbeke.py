"""Make ``tests/data/comparison_reference/van_gansbeke.pt`` by running Van Gansbeke et al.'s official code.

Usage: ``python scripts/comparison_reference_van_gansbeke.py <official checkout> [out.pt]``, the
checkout being wvangansbeke/Sparse-Depth-Completion @ a01ac3c (CC BY-NC 4.0: it is imported
from that path at run time only, never copied here). The official ``uncertainty_net(in_channels=4)``
is filled by ``tests/comparison_weights.py``'s rule (gain :data:`GAIN`), run unmodified on CPU in
eval mode without grad on seeded inputs at 96x128 (batch 1) and 64x80 (batch 2), and its
official criterion (``Loss.loss.MSE_loss``, the training default) is applied to each of the four
outputs as its ``main.py`` does. The fixture keeps the keys and shapes, the inputs, every output
and the losses: no weights.
"""
from __future__ import annotations

import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from comparison_weights import rule_state_dict  # noqa: E402

#: Scales the rule's uniform weights: keeps the depths at a few metres and the confidence
#: logits at a few units, so that the softmax fusion weighs both branches.
GAIN = 0.5
#: (height, width, batch) of each stored case.
SIZES = ((96, 128, 1), (64, 80, 2))
#: Official loss weights, ``main.py``'s defaults: fused, local (lidar), global (rgb), guidance.
WEIGHTS = {"out": 1.0, "lidar_out": 0.1, "precise_depth": 0.1, "global_features": 0.1}
OUTPUT_NAMES = ("out", "lidar_out", "precise_depth", "global_features")


def make_inputs(height: int, width: int, batch: int, seed: int) -> dict[str, torch.Tensor]:
    """uint8 RGB, sparse depth (10 %, 1-80 m) and denser ground truth (30 %), seeded."""
    generator = torch.Generator().manual_seed(seed)
    shape = (batch, 1, height, width)
    rgb = torch.randint(0, 256, (batch, 3, height, width), generator=generator, dtype=torch.uint8)
    depth = (1 + 79 * torch.rand(shape, generator=generator)) * (torch.rand(shape, generator=generator) < 0.1)
    gt = (1 + 79 * torch.rand(shape, generator=generator)) * (torch.rand(shape, generator=generator) < 0.3)
    return {"rgb": rgb, "depth": depth, "gt": gt}


def main(checkout: Path, out: Path) -> None:
    sys.path.insert(0, str(checkout))
    from Loss.loss import MSE_loss
    from Models.model import uncertainty_net

    net = uncertainty_net(in_channels=4)
    keys_and_shapes = [(key, tuple(value.shape)) for key, value in net.state_dict().items()]
    net.load_state_dict(rule_state_dict(dict(keys_and_shapes), gain=GAIN))
    net.eval()
    criterion = MSE_loss()
    fixture: dict = {"commit": "a01ac3c664664f648023564f66edb897202afbc6", "gain": GAIN,
                     "keys_and_shapes": keys_and_shapes,
                     "param_count": sum(p.numel() for p in net.parameters()),
                     "weights": WEIGHTS, "inputs": {}, "outputs": {}, "losses": {}}
    for seed, (height, width, batch) in enumerate(SIZES):
        size = f"{height}x{width}"
        inputs = make_inputs(height, width, batch, seed)
        rgb01 = inputs["rgb"].float() / 255.0
        with torch.no_grad():
            official = net(torch.cat([inputs["depth"], rgb01 * 255], 1))
        # Clones: the official outputs are views of larger maps, which torch.save would store whole.
        outputs = {name: value.clone() for name, value in zip(OUTPUT_NAMES, official)}
        losses = {name: float(criterion(value, inputs["gt"])) for name, value in outputs.items()}
        losses["total"] = sum(WEIGHTS[name] * losses[name] for name in OUTPUT_NAMES)
        fixture["inputs"][size], fixture["outputs"][size], fixture["losses"][size] = inputs, outputs, losses
        print(size, {k: round(v, 4) for k, v in losses.items()})
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(fixture, out)
    print(f"wrote {out} ({out.stat().st_size / 1e3:.0f} kB)")


if __name__ == "__main__":
    if len(sys.argv) not in (2, 3):
        sys.exit(__doc__)
    main(Path(sys.argv[1]),
         Path(sys.argv[2]) if len(sys.argv) == 3 else ROOT / "tests/data/comparison_reference/van_gansbeke.pt")
