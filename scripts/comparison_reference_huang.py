"""Make ``tests/data/comparison_reference/huang.pt`` by running Huang et al.'s official code.

Usage: ``python scripts/comparison_reference_huang.py <official checkout> [output]``, the
checkout being github.com/patrickwu2/Depth-Completion (commit 5461d45), run unmodified on the
CPU. Its network (``GatedConvSkipConnectionModel(9)``) and its boundary UNet (``UNet(1)``) are
filled by the rule of ``tests/comparison_weights.py`` (tied tensors share the value of the key
they alias, :func:`dmzoo.models.comparison.huang.official_alias`), fed seeded inputs stored as
the release stores them (depth and ground truth in PNG units of 1/4000 m, RGB, normals and
boundary as 8-bit PNG values), and their outputs and official losses are saved at 96x128 and
64x80. The official loader's normalisation is checked against dmzoo's PNG helpers on a 256x320
frame (its working size) before anything is written.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src"), str(ROOT / "tests")]

from comparison_weights import rule_state_dict  # noqa: E402
from dmzoo.losses.huang import sobel_edges  # noqa: E402
from dmzoo.models.comparison.huang import boundary_from_png, normals_from_png, official_alias  # noqa: E402

SIZES = ((96, 128), (64, 80))
NET_GAIN, UNET_GAIN = 2.0, 1.0
COMMIT = "5461d45477fa97cb014be1358b0f014f0d83f7cc"


def filled(module: torch.nn.Module, gain: float) -> dict[str, torch.Tensor]:
    """``module``'s state dict by the rule, aliases taking the value of the key they share."""
    shapes = {key: tuple(value.shape) for key, value in module.state_dict().items()}
    rule = rule_state_dict(shapes, gain=gain)
    return {key: rule[official_alias(key)].clone() for key in shapes}


def release_frame(height: int, width: int, batch: int, seed: int) -> dict[str, np.ndarray]:
    """Seeded frames in the release's stored forms (N first, H x W x C where the PNG has channels);
    the ground truth is smooth (waves, holes), so that its Sobel edges lie inside (0, 1)."""
    rng = np.random.default_rng(seed)
    depth = rng.integers(2000, 24000, (batch, height, width)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.4] = 0
    rows, cols = np.mgrid[0:height, 0:width]
    waves = [3000 * np.sin(rows / 9 + phase) * np.cos(cols / 13 - phase) for phase in rng.random(batch) * 6]
    gt = (12000 + np.stack(waves) + rng.integers(0, 40, (batch, height, width))).astype(np.uint16)
    gt[rng.random(gt.shape) < 0.1] = 0
    return {"rgb": rng.integers(0, 256, (batch, height, width, 3)).astype(np.uint8), "depth": depth, "gt": gt,
            "normal_png": rng.integers(0, 256, (batch, height, width, 3)).astype(np.uint8),
            "boundary_png": rng.integers(0, 256, (batch, height, width, 3)).astype(np.uint8)}


def check_helpers(data_loader) -> None:
    """dmzoo's PNG helpers give what the official collate gives at its working size."""
    frame = {key: value[0] for key, value in release_frame(256, 320, 1, seed=99).items()}
    item = {"scene_name": "x", "color": frame["rgb"], "depth": frame["depth"], "mask": (frame["depth"] > 0) * 1,
            "render_depth": frame["gt"], "normal": frame["normal_png"],
            "boundary": frame["boundary_png"][:, :, 2:3], "depth_boundary": frame["boundary_png"][:, :, 0]}
    batch = data_loader.customed_collate_fn_matterport([item])
    assert torch.equal(batch["normal"][0], normals_from_png(frame["normal_png"])), "normals_from_png"
    assert torch.equal(batch["boundary"][0], boundary_from_png(frame["boundary_png"])), "boundary_from_png"
    assert torch.equal(batch["depth"][0, 0], torch.from_numpy(frame["depth"] / np.float32(4000)).float())


def main(official: Path, output: Path) -> None:
    sys.path.insert(0, str(official))
    from depth_completion.data import data_loader
    from depth_completion.models.model import UNet, GatedConvSkipConnectionModel
    from depth_completion.utils import loss_func

    check_helpers(data_loader)
    torch.manual_seed(0)
    net, unet = GatedConvSkipConnectionModel(9), UNet(1)
    net_sd, unet_sd = filled(net, NET_GAIN), filled(unet, UNET_GAIN)
    net.load_state_dict(net_sd)
    unet.load_state_dict(unet_sd)
    net.eval()
    fixture = {"meta": {"repo": "patrickwu2/Depth-Completion", "commit": COMMIT, "torch": str(torch.__version__),
                        "weights": f"tests/comparison_weights.py rule, gain {NET_GAIN} (network) and {UNET_GAIN} "
                                   "(UNet), aliases tied (official_alias)",
                        "inputs": "depth, gt: uint16 / 4000 m; rgb: uint8 / 255; normal_png, boundary_png: "
                                  "uint8 N x H x W x 3 (normals_from_png, boundary_from_png)",
                        "losses": "bc target: dmzoo.losses.huang.sobel_edges(gt masked) as depth_boundary; "
                                  "UNet in eval and in train mode (batch statistics)"},
               "keys": {key: tuple(v.shape) for key, v in net_sd.items()},
               "unet_keys": {key: tuple(v.shape) for key, v in unet_sd.items()},
               "inputs": {}, "outputs": {}, "losses": {}}
    for index, (height, width) in enumerate(SIZES):
        stored = release_frame(height, width, 2, seed=index)
        rgb = torch.from_numpy(stored["rgb"]).permute(0, 3, 1, 2).float() / 255
        depth = torch.from_numpy(stored["depth"].astype(np.float32))[:, None] / 4000
        gt = torch.from_numpy(stored["gt"].astype(np.float32))[:, None] / 4000
        normals = torch.stack([normals_from_png(png) for png in stored["normal_png"]])
        boundary = torch.stack([boundary_from_png(png) for png in stored["boundary_png"]])
        feature = torch.cat([rgb, depth, normals, boundary, (depth > 0).float()], dim=1)
        with torch.no_grad():
            out = net(feature)
        batch = {"render_depth": gt, "depth_boundary": sobel_edges(gt) * (gt > 0)}
        losses = {}
        for mode in ("eval", "train"):
            unet.load_state_dict(unet_sd)
            unet.train(mode == "train")
            with torch.no_grad():
                boundary_out = unet(out) * (gt > 0)
            official_out = {"output_depth": out * (gt > 0), "output_boundary": boundary_out}
            losses[f"depth_L1_{mode}"] = float(loss_func.depth_L1_loss(official_out, batch))
            losses[f"bc_L1_{mode}"] = float(loss_func.bc_L1_loss(official_out, batch))
        key = f"{height}x{width}"
        fixture["inputs"][key] = {name: torch.from_numpy(value) for name, value in stored.items()}
        fixture["outputs"][key] = {"depth": out}
        fixture["losses"][key] = losses
        print(key, f"depth max |.| {out.abs().max():.4g}", losses)
    output.parent.mkdir(parents=True, exist_ok=True)
    torch.save(fixture, output)
    print(f"wrote {output} ({output.stat().st_size} bytes)")


if __name__ == "__main__":
    if len(sys.argv) not in (2, 3):
        sys.exit(__doc__)
    main(Path(sys.argv[1]), Path(sys.argv[2]) if len(sys.argv) == 3 else ROOT / "tests/data/comparison_reference/huang.pt")
