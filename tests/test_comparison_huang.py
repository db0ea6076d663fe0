"""Huang et al. 2019 (``huang2019``): the port against the official code's outputs and losses.

The fixture ``data/comparison_reference/huang.pt`` was made by
``scripts/comparison_reference_huang.py`` running the official code with the rule's weights.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from torch.nn import functional as F

import fixtures.datasets as F_data
from comparison_weights import rule_state_dict
from dmzoo.data.io import DataError
from dmzoo.data.matterport import MatterportDataModule
from dmzoo.losses import build_loss, get_loss
from dmzoo.losses.huang import HuangBoundaryConsistencyLoss
from dmzoo.models import create_model
from dmzoo.models.comparison.huang import HuangNet, boundary_from_png, normals_from_png, official_alias

FIXTURE = Path(__file__).parent / "data" / "comparison_reference" / "huang.pt"
SIZES = ("96x128", "64x80")
NET_GAIN, UNET_GAIN = 2.0, 1.0


def relative_error(actual: torch.Tensor, expected: torch.Tensor) -> float:
    return float((actual - expected).abs().max() / expected.abs().max())


@pytest.fixture(scope="module")
def reference():
    return torch.load(FIXTURE, weights_only=True)


def filled(keys: dict[str, tuple[int, ...]], gain: float) -> dict[str, torch.Tensor]:
    """The rule's state dict, aliases taking the value of the key they share (as the script fills it)."""
    rule = rule_state_dict(keys, gain=gain)
    return {key: rule[official_alias(key)] for key in keys}


@pytest.fixture(scope="module")
def boundary_loss(reference):
    """The official loss with its UNet filled by the rule (the tests reload it before use)."""
    loss = HuangBoundaryConsistencyLoss()
    loss.unet.load_state_dict(filled(reference["unet_keys"], UNET_GAIN), strict=True)
    return loss, {key: value.clone() for key, value in loss.unet.state_dict().items()}


@pytest.fixture(scope="module")
def net(reference):
    model = HuangNet().eval()
    model.load_state_dict(filled(reference["keys"], NET_GAIN), strict=True)
    return model


def inputs(reference, size: str) -> dict[str, torch.Tensor]:
    """The stored release-form inputs as the network takes them."""
    stored = reference["inputs"][size]
    return {"rgb": stored["rgb"].permute(0, 3, 1, 2).float() / 255,
            "depth": stored["depth"].float()[:, None] / 4000,
            "normals": torch.stack([normals_from_png(png.numpy()) for png in stored["normal_png"]]),
            "boundary": torch.stack([boundary_from_png(png.numpy()) for png in stored["boundary_png"]])}


def test_state_dict_has_the_official_keys_shapes_and_ties(reference, boundary_loss):
    model = HuangNet()
    state = model.state_dict()
    assert {key: tuple(value.shape) for key, value in state.items()} == reference["keys"]
    assert len(state) == 432
    for key, value in state.items():
        assert value.data_ptr() == state[official_alias(key)].data_ptr(), key
    assert sum(p.numel() for p in model.parameters()) == 6_558_434
    loss = boundary_loss[0]
    assert sum(p.numel() for p in loss.parameters()) == 13_394_177
    assert {key: tuple(value.shape) for key, value in loss.unet.state_dict().items()} == reference["unet_keys"]


@pytest.mark.parametrize("size", SIZES)
def test_outputs_equal_the_official_code(net, reference, size):
    with torch.no_grad():
        outputs = net.outputs(**inputs(reference, size))
    assert set(outputs) == {"depth"}
    expected = reference["outputs"][size]["depth"]
    assert outputs["depth"].shape == expected.shape
    assert relative_error(outputs["depth"], expected) < 1e-5


def test_an_odd_size_is_padded_to_4_and_cropped_back(net):
    generator = torch.Generator().manual_seed(3)
    rgb = torch.rand(1, 3, 29, 37, generator=generator)
    depth = torch.rand(1, 1, 29, 37, generator=generator) * 4 * (torch.rand(1, 1, 29, 37, generator=generator) > 0.3)
    normals = torch.rand(1, 3, 29, 37, generator=generator) - 0.5
    boundary = torch.rand(1, 1, 29, 37, generator=generator) - 0.5
    with torch.no_grad():
        out = net.outputs(rgb, depth, normals=normals, boundary=boundary)["depth"]
        pad = (0, 3, 0, 3)
        padded = net.official(F.pad(rgb, pad, mode="replicate"), F.pad(depth, pad), F.pad((depth > 0).float(), pad),
                              normals=F.pad(normals, pad, mode="replicate"),
                              boundary=F.pad(boundary, pad, mode="replicate"))["depth"]
    assert out.shape == (1, 1, 29, 37) and padded.shape == (1, 1, 32, 40)
    assert torch.equal(out, padded[..., :29, :37])


@pytest.mark.parametrize("mode", ["eval", "train"])
@pytest.mark.parametrize("size", SIZES)
def test_the_official_loss_equals_the_official_code(reference, boundary_loss, size, mode):
    loss, state = boundary_loss
    loss.unet.load_state_dict(state, strict=True)  # train mode moves the batch-norm statistics
    loss.train(mode == "train")
    gt = reference["inputs"][size]["gt"].float()[:, None] / 4000
    outputs = {"depth": reference["outputs"][size]["depth"]}
    with torch.no_grad():
        terms = loss.terms(outputs, gt)
        total = loss(outputs, gt)
    expected = reference["losses"][size]
    for name in ("depth_L1", "bc_L1"):
        assert terms[name].item() == pytest.approx(expected[f"{name}_{mode}"], rel=1e-5), name
    assert total.item() == pytest.approx(expected[f"depth_L1_{mode}"] + expected[f"bc_L1_{mode}"], rel=1e-5)


def test_gradients_reach_every_parameter_through_forward_and_the_loss(boundary_loss):
    model, loss = HuangNet(), boundary_loss[0].train()
    loss.zero_grad()
    generator = torch.Generator().manual_seed(0)
    rgb, depth = torch.rand(2, 3, 16, 16, generator=generator), torch.rand(2, 1, 16, 16, generator=generator) + 0.5
    guidance = {"normals": torch.rand(2, 3, 16, 16, generator=generator) - 0.5,
                "boundary": torch.rand(2, 1, 16, 16, generator=generator) - 0.5}
    model(rgb, depth, **guidance).sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())
    model.zero_grad()
    loss(model.outputs(rgb, depth, **guidance), depth * 2).backward()
    for name, parameters in (("network", model.parameters()), ("UNet", loss.parameters())):
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in parameters), name


def test_bad_keyword_inputs_are_refused_by_name():
    model, rgb, depth = HuangNet(), torch.rand(1, 3, 8, 8), torch.rand(1, 1, 8, 8)
    with pytest.raises(TypeError, match=r"unknown keyword inputs \['normal'\]; it takes: normals, boundary"):
        model(rgb, depth, normal=torch.zeros(1, 3, 8, 8))
    with pytest.raises(ValueError, match=r"normals must have 3 channel\(s\).*got 1"):
        model(rgb, depth, normals=torch.zeros(1, 1, 8, 8), boundary=torch.zeros(1, 1, 8, 8))
    with pytest.raises(ValueError, match="boundary must be N x C x H x W with the RGB's N, H and W"):
        model(rgb, depth, normals=torch.zeros(1, 3, 8, 8), boundary=torch.zeros(1, 1, 8, 4))
    with pytest.raises(ValueError, match="boundary not given and missing_guidance='error'"):
        HuangNet(missing_guidance="error")(rgb, depth, normals=torch.zeros(1, 3, 8, 8))
    with pytest.raises(ValueError, match="missing_guidance must be one of"):
        HuangNet(missing_guidance="mean")
    with pytest.raises(ValueError, match="output 'depth'"):
        HuangBoundaryConsistencyLoss()({"fused": depth}, depth)


def test_missing_guidance_gives_zeros_with_one_warning_naming_the_adaptation(net):
    rgb, depth = torch.rand(1, 3, 8, 12), torch.rand(1, 1, 8, 12)
    model = HuangNet().eval()
    model.load_state_dict(net.state_dict())
    with pytest.warns(UserWarning, match="adaptation of the paper's input"), torch.no_grad():
        without = model(rgb, depth)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with torch.no_grad():
            again = model(rgb, depth)
            zeros = model(rgb, depth, normals=torch.zeros(1, 3, 8, 12), boundary=torch.zeros(1, 1, 8, 12))
    assert torch.equal(without, again) and torch.equal(without, zeros)


def test_png_helpers_normalise_as_the_official_loader(tmp_path):
    png = np.random.default_rng(0).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    Image.fromarray(png).save(tmp_path / "x_normal_est.png")
    read = np.asarray(Image.open(tmp_path / "x_normal_est.png"))
    normals, boundary = normals_from_png(read), boundary_from_png(read)
    assert normals.shape == (3, 4, 5) and boundary.shape == (1, 4, 5)
    assert torch.equal(normals, torch.from_numpy((png.astype(np.float32) - 90) / 180).permute(2, 0, 1))
    assert torch.equal(boundary[0], torch.from_numpy((png[..., 2].astype(np.float32) - 127.5) / 255))
    assert normals_from_png(np.full((1, 1, 3), 90, np.uint8)).abs().max() == 0
    # Pillow, the official reader, keeps the high byte of a 16-bit colour PNG.
    assert torch.equal(normals_from_png(png.astype(np.uint16) * 256 + 7), normals)
    with pytest.raises(ValueError, match="H x W x 3 PNG array"):
        boundary_from_png(png[..., 0])
    with pytest.raises(ValueError, match="uint8 .* got float32"):
        normals_from_png(png.astype(np.float32))


def test_registration_pretrained_and_the_system_trains_the_unet():
    with pytest.raises(ValueError, match=r"huang2019\.mp3d"):
        create_model("huang2019", pretrained=True)
    from dmzoo.module import DepthCompletionSystem

    system = DepthCompletionSystem(model="huang2019", loss="huang_boundary_consistency", lr=1e-4)
    optimizer = system.configure_optimizers()
    unet = {id(p) for p in system.loss.losses["huang_boundary_consistency"].unet.parameters()}
    groups = [{id(p) for p in group["params"]} for group in optimizer.param_groups]
    assert unet in groups and optimizer.param_groups[groups.index(unet)]["lr"] == 1e-4
    assert build_loss("huang_boundary_consistency").takes_outputs
    assert isinstance(get_loss("huang_boundary_consistency"), HuangBoundaryConsistencyLoss)


def test_matterport_guidance_reads_the_release_normals_and_boundary_into_the_batch(tmp_path):
    fixture = F_data.write_matterport(tmp_path, size=(64, 80), guidance=True)
    dm = MatterportDataModule(fixture.root, image_size=(64, 80), guidance=True, eval_crop=(32, 40),
                              crop_anchor="bottom", batch_size=2)
    dm.setup("test")
    batch = next(iter(dm.test_dataloader()))
    files = [fixture.files[frame] for frame in fixture.frames["test"]]
    normals = torch.stack([normals_from_png(np.asarray(Image.open(f["normals"]))) for f in files])
    boundary = torch.stack([boundary_from_png(np.asarray(Image.open(f["boundary"]))) for f in files])
    assert batch["normals"].shape == (2, 3, 32, 40) and batch["boundary"].shape == (2, 1, 32, 40)
    assert torch.equal(batch["normals"], normals[..., 32:, 20:60])
    assert torch.equal(batch["boundary"], boundary[..., 32:, 20:60])
    assert "normals" not in MatterportDataModule(fixture.root, image_size=(64, 80)).build_dataset("test")[0]


def test_matterport_guidance_names_a_missing_estimate_and_refuses_augmentation(tmp_path):
    fixture = F_data.write_matterport(tmp_path, size=(64, 80), guidance=True)
    missing = fixture.files[fixture.frames["test"][1]]["boundary"]
    missing.unlink()
    dm = MatterportDataModule(fixture.root, image_size=(64, 80), guidance=True)
    with pytest.raises(DataError, match=rf"{missing.name}: boundary estimate .* is missing .* pass guidance=False"):
        dm.build_dataset("test")
    with pytest.raises(ValueError, match="guidance=True cannot be augmented"):
        MatterportDataModule(fixture.root, guidance=True, augment=True)
    with pytest.raises(ValueError, match="use layout='huang'"):
        MatterportDataModule(fixture.root, guidance=True, layout="zhang")
