"""van_gansbeke2019 against the official code's outputs (``data/comparison_reference/van_gansbeke.pt``,
made by ``scripts/comparison_reference_van_gansbeke.py``), its loss ``gansbeke_mse`` and its Cityscapes start."""
from pathlib import Path

import pytest
import torch
from torch.nn import functional as F

import dmzoo
from comparison_weights import rule_state_dict
from dmzoo.losses import GansbekeMSELoss, get_loss
from dmzoo.models.comparison import straight_through_clamp
from dmzoo.models.comparison.van_gansbeke import VanGansbeke2019

FIXTURE = Path(__file__).parent / "data" / "comparison_reference" / "van_gansbeke.pt"
SIZES = ("96x128", "64x80")
#: ERFNet's encoder-only classifier: in the official state dict, not in the official forward.
UNUSED = ("depthnet.encoder.output_conv.weight", "depthnet.encoder.output_conv.bias")


@pytest.fixture(scope="module")
def fixture():
    return torch.load(FIXTURE, weights_only=True)


@pytest.fixture(scope="module")
def model(fixture):
    net = dmzoo.create_model("van_gansbeke2019").eval()
    net.load_state_dict(rule_state_dict(dict(fixture["keys_and_shapes"]), gain=fixture["gain"]))
    return net


def rel_error(value, reference):
    return float((value - reference).abs().max() / reference.abs().max())


def rgb01(inputs):
    return inputs["rgb"].float() / 255.0


def test_state_dict_and_parameter_count_are_the_official_ones(fixture):
    net = VanGansbeke2019()
    assert [(k, tuple(v.shape)) for k, v in net.state_dict().items()] == \
        [(k, tuple(s)) for k, s in fixture["keys_and_shapes"]]
    assert sum(p.numel() for p in net.parameters()) == fixture["param_count"] == 2_545_140
    assert (net.multiple, net.main_output, net.test_max_depth) == (8, "out", 85.0)
    assert net.code_licence == net.weights_licence == "CC BY-NC 4.0 (non-commercial)"


@pytest.mark.parametrize("size", SIZES)
def test_every_output_equals_the_official_code(fixture, model, size):
    inputs, reference = fixture["inputs"][size], fixture["outputs"][size]
    with torch.no_grad():
        outputs = model.outputs(rgb01(inputs), inputs["depth"])
    assert sorted(outputs) == sorted(reference) == ["global_features", "lidar_out", "out", "precise_depth"]
    for name, value in reference.items():
        assert outputs[name].shape == value.shape
        assert rel_error(outputs[name], value) < 1e-5, name


def test_odd_size_is_the_official_function_on_the_padded_input_cropped(model, rgbd):
    rgb, depth = rgbd(n=1, h=29, w=43)
    with torch.no_grad():
        outputs = model.outputs(rgb, depth)
        padded = model.official(F.pad(rgb, (0, 5, 0, 3), mode="replicate"), F.pad(depth, (0, 5, 0, 3)),
                                F.pad((depth > 0).float(), (0, 5, 0, 3)))
        log_depth = model(rgb, depth)
    assert {name: tuple(v.shape) for name, v in outputs.items()} == {
        "out": (1, 1, 29, 43), "lidar_out": (1, 2, 29, 43), "precise_depth": (1, 1, 29, 43),
        "global_features": (1, 1, 29, 43)}
    for name, value in padded.items():
        assert torch.equal(outputs[name], value[..., :29, :43]), name
    # forward: the log of the fused depth, clamped below at min_depth (straight-through).
    assert torch.equal(log_depth, straight_through_clamp(outputs["out"], model.min_depth).log())
    assert float(log_depth.min()) == pytest.approx(float(torch.tensor(model.min_depth).log()), abs=1e-3)


@pytest.mark.parametrize("size", SIZES)
def test_official_loss_equals_the_official_criterion(fixture, size):
    inputs, reference, losses = fixture["inputs"][size], fixture["outputs"][size], fixture["losses"][size]
    loss = get_loss("gansbeke_mse")
    terms = loss.terms(reference, inputs["gt"])
    for name, value in terms.items():
        assert abs(float(value) - losses[name]) <= 1e-5 * losses[name], name
    assert abs(float(loss(reference, inputs["gt"])) - losses["total"]) <= 1e-5 * losses["total"]


def test_loss_weights_mask_and_empty_batch():
    gt = torch.tensor([[[[2.0, 0.0], [4.0, 1.0]]]])
    outputs = {"out": torch.full((1, 1, 2, 2), 3.0), "lidar_out": torch.tensor([[[[1.0, 9.0], [4.0, 1.0]]] * 2]),
               "precise_depth": torch.zeros(1, 1, 2, 2), "global_features": torch.ones(1, 1, 2, 2)}
    outputs["lidar_out"] = outputs["lidar_out"].reshape(1, 2, 2, 2)
    terms = GansbekeMSELoss().terms(outputs, gt)
    # Valid pixels: gt 2, 4, 1. out 3: (1 + 1 + 4) / 3; lidar depth channel 1, 4, 1: (1 + 0 + 0) / 3.
    assert {k: round(float(v), 6) for k, v in terms.items()} == {
        "out": 2.0, "lidar_out": round(1 / 3, 6), "precise_depth": 7.0, "global_features": round(10 / 3, 6)}
    weighted = GansbekeMSELoss(wpred=0.0, wlid=3.0, wrgb=0.0, wguide=0.0)(outputs, gt)
    assert float(weighted) == pytest.approx(1.0)
    masked = GansbekeMSELoss().terms(outputs, gt, mask=torch.tensor([[[[True, True], [False, True]]]]))
    assert float(masked["out"]) == pytest.approx(2.5)
    empty = {k: v.clone().requires_grad_() for k, v in outputs.items()}
    value = GansbekeMSELoss()(empty, torch.zeros_like(gt))
    value.backward()
    assert float(value.detach()) == 0.0 and torch.equal(empty["out"].grad, torch.zeros_like(gt))


def test_gradients_reach_every_used_parameter_through_forward_and_the_loss(rgbd):
    torch.manual_seed(0)
    net = VanGansbeke2019().eval()
    rgb, depth = rgbd(n=1, h=24, w=32)
    for name, value in (("forward", lambda: net(rgb, depth).mean()),
                        ("loss", lambda: get_loss("gansbeke_mse")(net.outputs(rgb, depth), depth + 1))):
        net.zero_grad(set_to_none=True)
        value().backward()
        missing = [k for k, p in net.named_parameters() if k not in UNUSED
                   and (p.grad is None or not torch.isfinite(p.grad).all() or not p.grad.abs().sum() > 0)]
        assert missing == [], name
        assert all(net.get_parameter(k).grad is None for k in UNUSED), name
    # Frozen, so that DDP waits for no gradient of theirs (it would leave their bucket unreduced).
    assert [k for k, p in net.named_parameters() if not p.requires_grad] == list(UNUSED)


def test_bad_inputs_and_arguments_are_refused(model, rgbd):
    rgb, depth = rgbd(n=1, h=16, w=16)
    with pytest.raises(TypeError, match=r"unknown keyword inputs \['normals'\]; it takes: none"):
        model.outputs(rgb, depth, normals=torch.zeros(1, 3, 16, 16))
    with pytest.raises(ValueError, match=r"missing \['lidar_out', 'precise_depth', 'global_features'\]"):
        get_loss("gansbeke_mse")({"out": depth}, depth)
    with pytest.raises(ValueError, match=r"gt must be N x 1 x H x W"):
        get_loss("gansbeke_mse")(model.outputs(rgb, depth), depth[:, :, :8])
    with pytest.raises(ValueError, match=r"wlid must be a number >= 0, got -1"):
        GansbekeMSELoss(wlid=-1)
    with pytest.raises(ValueError, match=r"Accepted keyword arguments: \['wpred', 'wlid', 'wrgb', 'wguide'\]"):
        get_loss("gansbeke_mse", weight_out=1.0)
    with pytest.raises(ValueError, match=r"van_gansbeke2019\.kitti.*erfnet_pretrained\.pth"):
        dmzoo.create_model("van_gansbeke2019", pretrained=True)


def cityscapes_erfnet_state_dict():
    """A state dict in the naming of the ERFNet authors' Cityscapes file (``module.`` prefix, 3-channel
    input, 20 classes, decoder ``layers.<i>`` of 64 then 16 channels, no ``num_batches_tracked``)."""
    shapes = {k: tuple(v.shape) for k, v in VanGansbeke2019().depthnet.encoder.state_dict().items()
              if not k.endswith("num_batches_tracked")}
    shapes = {f"encoder.{k}": s for k, s in shapes.items()}
    shapes.update({"encoder.initial_block.conv.weight": (13, 3, 3, 3), "encoder.initial_block.conv.bias": (13,),
                   "encoder.output_conv.weight": (20, 128, 1, 1), "encoder.output_conv.bias": (20,),
                   "decoder.output_conv.weight": (16, 20, 2, 2), "decoder.output_conv.bias": (20,)})
    for index, (channels, up_from) in enumerate([(64, 128), (64, 0), (64, 0), (16, 64), (16, 0), (16, 0)]):
        prefix = f"decoder.layers.{index}"
        if up_from:
            shapes.update({f"{prefix}.conv.weight": (up_from, channels, 3, 3), f"{prefix}.conv.bias": (channels,)})
            shapes.update({f"{prefix}.bn.{leaf}": (channels,) for leaf in ("weight", "bias", "running_mean",
                                                                           "running_var")})
            continue
        for conv, kernel in (("conv3x1_1", (3, 1)), ("conv1x3_1", (1, 3)), ("conv3x1_2", (3, 1)),
                             ("conv1x3_2", (1, 3))):
            shapes.update({f"{prefix}.{conv}.weight": (channels, channels, *kernel),
                           f"{prefix}.{conv}.bias": (channels,)})
        shapes.update({f"{prefix}.{bn}.{leaf}": (channels,) for bn in ("bn1", "bn2")
                       for leaf in ("weight", "bias", "running_mean", "running_var")})
    return {f"module.{k}": v for k, v in rule_state_dict(shapes).items()}


def test_cityscapes_start_loads_the_matching_erfnet_tensors(tmp_path):
    state = cityscapes_erfnet_state_dict()
    torch.save(state, tmp_path / "erfnet_pretrained.pth")
    torch.manual_seed(3)
    started = dmzoo.create_model("van_gansbeke2019", pretrained=tmp_path / "erfnet_pretrained.pth")
    torch.manual_seed(3)
    fresh = dmzoo.create_model("van_gansbeke2019")
    loaded = {k for k, v in state.items() if k.startswith("module.encoder.")
              and not k.startswith(("module.encoder.initial_block.conv.", "module.encoder.output_conv."))}
    assert len(loaded) == 224  # every encoder tensor but the input convolution and the head
    for key, value in started.state_dict().items():
        source = state.get(f"module.{key.removeprefix('depthnet.')}") if key.startswith("depthnet.") else None
        expected = source if f"module.{key.removeprefix('depthnet.')}" in loaded else fresh.state_dict()[key]
        assert torch.equal(value, expected), key


def test_cityscapes_start_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"erfnet_pretrained\.pth.*wvangansbeke/Sparse-Depth-Completion"):
        dmzoo.create_model("van_gansbeke2019", pretrained=tmp_path / "erfnet_pretrained.pth")
    torch.save({"conv.weight": torch.zeros(3, 3)}, tmp_path / "other.pth")
    with pytest.raises(ValueError, match=r"other\.pth' holds no ERFNet tensor.*pass erfnet_pretrained\.pth"):
        dmzoo.create_model("van_gansbeke2019", pretrained=tmp_path / "other.pth")
    torch.save([torch.zeros(1)], tmp_path / "list.pth")
    with pytest.raises(ValueError, match=r"list\.pth' is not a state dict of tensors \(it holds a list\)"):
        dmzoo.create_model("van_gansbeke2019", pretrained=tmp_path / "list.pth")
