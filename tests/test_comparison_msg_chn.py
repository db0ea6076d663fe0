"""MSG-CHN (``msg_chn``) computes its official code's function; ``msg_chn_mse`` is its official loss.

The fixture ``data/comparison_reference/msg_chn.pt`` was made by running the official code
(``scripts/comparison_reference_msg_chn.py``) on the weights of ``comparison_weights.py``.
"""
from pathlib import Path

import pytest
import torch
from comparison_weights import rule_state_dict

import dmzoo
from dmzoo.export import export_torchscript
from dmzoo.losses import MSGCHNLoss, build_loss, get_loss
from dmzoo.models.comparison.msg_chn import MSGCHN

FIXTURE = torch.load(Path(__file__).parent / "data" / "comparison_reference" / "msg_chn.pt", weights_only=True)
OUTPUTS = ("output_d11", "output_d12", "output_d14")


def relative_error(got, expected):
    return float((got - expected).abs().max() / expected.abs().max())


@pytest.fixture(scope="module")
def model():
    net = dmzoo.create_model("msg_chn").eval()
    net.load_state_dict(rule_state_dict(FIXTURE["keys"], gain=FIXTURE["meta"]["gain"]))
    return net


def fixture_inputs(size):
    data = FIXTURE["inputs"][size]
    return data["rgb"].float() / 255, data["depth"], data["gt"]


def test_state_dict_keys_shapes_and_parameter_count_are_the_official_ones(model):
    assert {k: tuple(v.shape) for k, v in model.state_dict().items()} == FIXTURE["keys"]
    assert sum(p.numel() for p in model.parameters()) == FIXTURE["meta"]["param_count"] == 363_971


@pytest.mark.parametrize("size", ["96x128", "64x80"])
def test_every_official_output_matches_the_official_code(model, size):
    rgb, depth, _ = fixture_inputs(size)
    with torch.no_grad():
        outputs = model.outputs(rgb, depth)
    assert sorted(outputs) == sorted(OUTPUTS)
    for name in OUTPUTS:
        assert relative_error(outputs[name], FIXTURE["outputs"][size][name]) < 1e-5, name


def test_an_odd_size_is_the_official_function_on_the_padded_input_cropped(model):
    rgb, depth, _ = fixture_inputs("61x83")
    with torch.no_grad():
        outputs = model.outputs(rgb, depth)
        log_depth = model(rgb, depth)
    for name in OUTPUTS:
        assert outputs[name].shape == (1, 1, 61, 83)
        assert relative_error(outputs[name], FIXTURE["outputs"]["61x83"][name]) < 1e-5, name
    torch.testing.assert_close(log_depth.exp(), outputs["output_d11"].clamp_min(model.min_depth), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("size", ["96x128", "64x80", "61x83"])
def test_the_official_loss_equals_the_official_values_at_each_stage(size):
    outputs, gt = FIXTURE["outputs"][size], FIXTURE["inputs"][size]["gt"]
    expected = FIXTURE["losses"][size]
    loss = get_loss("msg_chn_mse")
    for epoch, total in ((0, "total_epoch_1"), (5, "total_epoch_6"), (10, "total_epoch_11")):
        loss.set_epoch(epoch)
        assert float(loss(outputs, gt)) == pytest.approx(expected[total], rel=1e-5), total
    for name in OUTPUTS:
        alone = MSGCHNLoss(schedule=((0, {name: 1.0}),))
        assert float(alone(outputs, gt)) == pytest.approx(expected[name], rel=1e-5), name


def test_the_schedule_changes_at_the_official_epochs():
    loss = MSGCHNLoss()
    seen = {}
    for epoch in (0, 4, 5, 9, 10, 49):
        loss.set_epoch(epoch)
        seen[epoch] = loss.weights
    everything = {"output_d11": 1.0, "output_d12": 1.0, "output_d14": 1.0}
    assert seen[0] == seen[4] == everything
    assert seen[5] == seen[9] == {"output_d11": 1.0, "output_d12": 0.1, "output_d14": 0.1}
    assert seen[10] == seen[49] == {"output_d11": 1.0}


def test_the_loss_counts_pixels_over_the_batch_and_ignores_missing_ground_truth():
    gt = torch.tensor([[[[2.0, 0.0]]], [[[1.0, 3.0]]]])
    prediction = torch.tensor([[[[1.0, float("nan")]]], [[[1.0, 1.0]]]], requires_grad=True)
    loss = MSGCHNLoss(schedule=((0, {"output_d11": 1.0}),))
    value = loss({"output_d11": prediction}, gt)
    assert float(value.detach()) == pytest.approx((1.0 + 0.0 + 4.0) / 3)  # one mean over the 3 valid pixels
    value.backward()
    assert torch.equal(prediction.grad, torch.tensor([[[[-2 / 3, 0.0]]], [[[0.0, -4 / 3]]]]))
    nothing_valid = torch.zeros_like(gt, dtype=torch.bool)
    assert float(loss({"output_d11": prediction.detach()}, gt, mask=nothing_valid)) == 0.0


def test_gradients_reach_every_parameter_through_forward_and_the_official_loss(rgbd):
    torch.manual_seed(0)
    net = dmzoo.create_model("msg_chn")
    rgb, depth = rgbd(h=16, w=32)
    net(rgb, depth).mean().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.parameters())
    net.zero_grad(set_to_none=True)
    build_loss("msg_chn_mse")(net(rgb, depth), depth, outputs=net.outputs(rgb, depth))[0].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.parameters())


def test_a_torchscript_trace_from_a_small_padded_example_serves_other_sizes(model, tmp_path):
    # min_trace_side is 1: every resize is by a fixed factor. The example needs padding on both
    # sides, so that the trace records the padding (ComparisonNet pads only where needed).
    path = export_torchscript(model, tmp_path / "msg_chn.pt", example_size=(17, 17), output="log_depth")
    rgb, depth, _ = fixture_inputs("61x83")
    with torch.no_grad():
        torch.testing.assert_close(torch.jit.load(str(path))(rgb, depth), model(rgb, depth), rtol=1e-5, atol=1e-5)


def test_class_facts_and_registration():
    assert "msg_chn" in dmzoo.list_models()
    assert (MSGCHN.multiple, MSGCHN.main_output, MSGCHN.extra_inputs) == (16, "output_d11", ())
    assert (MSGCHN.code_licence, MSGCHN.weights_licence) == ("Apache-2.0", "unstated (the repository's code is Apache-2.0)")
    assert isinstance(get_loss("msg_chn_mse"), MSGCHNLoss) and get_loss("msg_chn_mse").takes_outputs


def test_bad_inputs_are_refused_with_the_fix(rgbd):
    net = dmzoo.create_model("msg_chn")
    rgb, depth = rgbd(h=16, w=16)
    with pytest.raises(TypeError, match=r"unknown keyword inputs \['normals'\]; it takes: none"):
        net(rgb, depth, normals=rgb)
    with pytest.raises(ValueError, match=r"pretrained tag msg_chn\.kitti"):
        dmzoo.create_model("msg_chn", pretrained=True)
    loss = MSGCHNLoss()
    with pytest.raises(ValueError, match=r"needs MSG-CHN's official outputs \['output_d12', 'output_d14'\]"):
        loss({"output_d11": depth}, depth)
    with pytest.raises(ValueError, match=r"output_d11 has shape \(2, 1, 8, 8\) but gt has \(2, 1, 16, 16\)"):
        MSGCHNLoss(schedule=((0, {"output_d11": 1.0}),))({"output_d11": depth[..., :8, :8]}, depth)
    with pytest.raises(ValueError, match="epoch must be >= 0"):
        loss.set_epoch(-1)
    with pytest.raises(ValueError, match=r"start at epoch 0 and increase, got first epochs \[0, 5, 5\]"):
        MSGCHNLoss(schedule=((0, {"output_d11": 1.0}), (5, {"output_d11": 1.0}), (5, {"output_d11": 1.0})))
    with pytest.raises(ValueError, match=r"unknown outputs \['output_d18'\]"):
        MSGCHNLoss(schedule=((0, {"output_d18": 1.0}),))
    with pytest.raises(ValueError, match="weights must be >= 0 with one > 0"):
        MSGCHNLoss(schedule=((0, {"output_d11": 0.0}),))
