"""PromptDA (transformers' PromptDepthAnythingForDepthEstimation) as a zoo model, on a tiny random config."""
import huggingface_hub.constants
import lightning as L
import numpy as np
import pytest
import torch

pytest.importorskip("transformers")
import transformers  # noqa: E402
from transformers.models.prompt_depth_anything.image_processing_prompt_depth_anything import (  # noqa: E402
    _get_resize_output_image_size)

import dmzoo  # noqa: E402
from dmzoo import DepthCompletionSystem  # noqa: E402
from dmzoo.models.prompt_da import multiple_of_patch  # noqa: E402

#: A PromptDA of 0.2 M parameters: DINOv2 of width 32 and 4 blocks, with the sigmoid ("metric") head;
#: the released variants' ReLU ("relative") head is tested from random weights too.
TINY = dict(backbone_config=dict(model_type="dinov2", hidden_size=32, num_hidden_layers=4, num_attention_heads=2,
                                 intermediate_size=64, image_size=518, patch_size=14, out_indices=[1, 2, 3, 4],
                                 apply_layernorm=True, reshape_hidden_states=False),
            reassemble_hidden_size=32, neck_hidden_sizes=[8, 16, 32, 32], fusion_hidden_size=16, head_hidden_size=8,
            depth_estimation_type="metric")
IMAGENET = dict(image_mean=[0.485, 0.456, 0.406], image_std=[0.229, 0.224, 0.225])


@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    return dmzoo.create_model("prompt_da_vits", config=TINY).eval()


def test_registered_with_hub_tags():
    assert {"prompt_da_vits", "prompt_da_vitl"} <= set(dmzoo.list_models())
    assert dmzoo.list_models("prompt_da_*", pretrained=True) == ["prompt_da_vitl.hf", "prompt_da_vits.hf"]
    tag = dmzoo.models.HUB_TAGS["prompt_da_vitl.hf"]
    assert tag.repo_id == "depth-anything/prompt-depth-anything-vitl-hf" and tag.licence == "Apache-2.0"


@pytest.mark.parametrize("size", [(37, 51), (20, 29), (64, 33)])
def test_log_metres_at_the_input_size_and_metres_in_metres_out(tiny, rgbd, size):
    rgb, depth = rgbd(h=size[0], w=size[1])
    with torch.no_grad():
        log_depth = tiny(rgb, depth)
        # The prompt is min-max normalised and the output denormalised: metres scale through exactly.
        doubled = tiny(rgb, 2 * depth)
    assert log_depth.shape == (2, 1, *size) and torch.isfinite(log_depth).all()
    torch.testing.assert_close(doubled, log_depth + torch.log(torch.tensor(2.0)), atol=1e-4, rtol=0)
    grid = tiny.network_size(*size)
    assert grid[0] % 14 == 0 and grid[1] % 14 == 0


def test_grid_rounding_is_the_image_processors():
    for height in range(1, 120, 3):
        for width in (5, 14, 21, 49, 100):
            expected = _get_resize_output_image_size(torch.zeros(3, height, width), (height, width),
                                                     keep_aspect_ratio=True, multiple=14)
            # Below 7 pixels the processor rounds to 0; the wrapper keeps one patch.
            assert (multiple_of_patch(height), multiple_of_patch(width)) == tuple(max(v, 14) for v in expected)


def test_wrapper_equals_transformers_processor_and_forward(tiny, rgbd):
    rgb, depth = rgbd(n=1, h=45, w=60)
    processor = transformers.PromptDepthAnythingImageProcessor(
        do_resize=True, size={"height": 45, "width": 60}, keep_aspect_ratio=True, ensure_multiple_of=14,
        do_rescale=False, **IMAGENET)
    inputs = processor(images=[rgb[0]], prompt_depth=[depth[0, 0] * 1000], return_tensors="pt")  # millimetres
    ours_pixels, ours_prompt = tiny.prepare(*tiny.normalize(rgb, depth, (depth > 0).float()))
    torch.testing.assert_close(ours_pixels, inputs["pixel_values"], atol=1e-5, rtol=0)
    torch.testing.assert_close(ours_prompt, inputs["prompt_depth"])
    with torch.no_grad():
        outputs = tiny.net(**inputs)
        reference = processor.post_process_depth_estimation(outputs, target_sizes=[(45, 60)])[0]["predicted_depth"]
        ours = tiny(rgb, depth)
    torch.testing.assert_close(ours[0, 0], reference.clamp_min(1e-3).log(), atol=1e-5, rtol=0)


def test_constant_prompt_is_nudged_like_the_processor(tiny):
    depth = torch.full((1, 1, 28, 28), 2.0)
    _, prompt = tiny.prepare(torch.zeros(1, 3, 28, 28), depth)
    assert prompt[0, 0, 0, 0] == pytest.approx(2.0 + 1e-6) and (prompt.flatten()[1:] == 2.0).all()
    with torch.no_grad():
        assert torch.isfinite(tiny(torch.rand(1, 3, 28, 28), depth)).all()


@pytest.mark.parametrize("head", ["relative", "metric"])
def test_random_weights_vary_over_pixels_and_inputs_and_one_step_trains_encoder_and_head(rgbd, head):
    # transformers' init alone gave a log depth of std 1e-6 (log(min_depth) everywhere, for the
    # relative head) and zero gradients; each seed draws another network.
    for seed in range(3):
        torch.manual_seed(seed)
        model = dmzoo.create_model("prompt_da_vits", config=dict(TINY, depth_estimation_type=head))
        rgb, depth = rgbd(n=2, h=28, w=42, seed=seed, hole_fraction=0.3)
        valid = depth > 0
        target = depth.clamp_min(1e-3).log()
        optimiser = torch.optim.SGD(model.parameters(), lr=1e-2)

        def loss_and_output():
            log_depth = model(rgb, depth)
            return (log_depth - target).abs()[valid].mean(), log_depth

        loss, log_depth = loss_and_output()
        assert bool((log_depth.exp() > 2e-3).all())  # above the min_depth clamp, where gradients vanish
        assert float(log_depth.std(dim=(1, 2, 3)).min()) > 3e-4  # across the pixels of each image
        assert float((log_depth[0] - log_depth[1]).abs().mean()) > 3e-4  # across inputs
        loss.backward()
        for part in (model.net.head, model.net.neck, model.net.backbone.embeddings, model.net.backbone.encoder):
            assert sum(float(p.grad.abs().sum()) for p in part.parameters() if p.grad is not None) > 0, (seed, part)
        optimiser.step()
        with torch.no_grad():
            assert float(loss_and_output()[0]) < float(loss)


class GradientNorms(L.Callback):
    def __init__(self):
        self.norms = []

    def on_after_backward(self, trainer, module):
        groups = module.model.parameter_groups()
        self.norms.append({g["name"]: sum(float(p.grad.abs().sum()) for p in g["params"] if p.grad is not None)
                           for g in groups})


def test_two_step_fit_reaches_encoder_and_head_and_checkpoint_round_trip(tmp_path, sample_datamodule):
    L.seed_everything(0)
    module = DepthCompletionSystem(model="prompt_da_vits", model_kwargs={"config": TINY}, lr=1e-4, loss="log_l1")
    norms = GradientNorms()
    trainer = L.Trainer(accelerator="cpu", devices=1, max_steps=2, limit_val_batches=0, logger=False,
                        enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path,
                        callbacks=[norms])
    trainer.fit(module, sample_datamodule())
    assert len(norms.norms) == 2 and all(n["encoder"] > 0 and n["decoder"] > 0 for n in norms.norms)
    assert [g["lr"] for g in trainer.optimizers[0].param_groups] == [1e-4, 1e-3]  # decoder at 10x
    path = tmp_path / "prompt_da.ckpt"
    trainer.save_checkpoint(path)
    restored = DepthCompletionSystem.load_from_checkpoint(path).eval()
    rgb, depth = torch.rand(1, 3, 30, 40), 1 + torch.rand(1, 1, 30, 40)
    with torch.no_grad():
        torch.testing.assert_close(restored(rgb, depth), module.eval()(rgb, depth))
    completed = dmzoo.complete((rgb[0].permute(1, 2, 0).numpy() * 255).astype("uint8"), depth[0, 0].numpy(), path)
    assert completed.shape == (30, 40) and (completed > 0).all()


def test_local_folder_and_file_load(tiny, tmp_path, rgbd):
    rgb, depth = rgbd(n=1, h=28, w=42)
    tiny.net.save_pretrained(tmp_path / "promptda")
    with pytest.warns(UserWarning, match="differs from dmzoo's vits architecture"):
        folder = dmzoo.create_model("prompt_da_vits", pretrained=str(tmp_path / "promptda")).eval()
    weights = tmp_path / "promptda" / "model.safetensors"
    from_file = dmzoo.create_model("prompt_da_vits", pretrained=str(weights), config=TINY).eval()
    with torch.no_grad():
        expected = tiny(rgb, depth)
        torch.testing.assert_close(folder(rgb, depth), expected)
        torch.testing.assert_close(from_file(rgb, depth), expected)


def test_offline_hub_error_names_the_hub_id_and_the_local_way(monkeypatch):
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(RuntimeError) as error:
        dmzoo.create_model("prompt_da_vitl.hf", pretrained=True)
    message = str(error.value)
    assert "'depth-anything/prompt-depth-anything-vitl-hf'" in message
    assert "huggingface-cli download depth-anything/prompt-depth-anything-vitl-hf" in message
    assert "dmzoo.create_model('prompt_da_vitl', pretrained='promptda')" in message


@pytest.fixture(scope="module")
def varied():
    """The tiny PromptDA with a re-drawn head: its output varies over the image by metres (the
    default init's by centimetres), so an export that changed the grid or the resizes would show."""
    torch.manual_seed(0)
    model = dmzoo.create_model("prompt_da_vits", config=TINY).eval()
    with torch.no_grad():
        for parameter in model.net.head.parameters():
            parameter.normal_(0, 0.3)
    return model


@pytest.mark.slow
def test_onnx_export_at_the_example_size_matches_pytorch_in_onnxruntime(tmp_path, varied, rgbd):
    onnxruntime = pytest.importorskip("onnxruntime")
    from dmzoo.export import export_onnx

    size = (40, 52)  # neither a multiple of 14: the grid (42, 56) rounds both
    with pytest.warns(UserWarning, match=r"PromptDA exports at a fixed input size \(its patch grid is the input "
                                         r"size rounded by Python's round.*takes 1 x 3 x 40 x 52 RGB"):
        path = export_onnx(varied, tmp_path / "prompt_da.onnx", example_size=size, optimize=False)
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [tuple(i.shape) for i in session.get_inputs()] == [(1, 3, 40, 52), (1, 1, 40, 52)]
    for seed in (1, 2):
        rgb, depth = rgbd(n=1, h=size[0], w=size[1], seed=seed, hole_fraction=0.3)
        with torch.no_grad():
            expected = varied(rgb, depth).exp().numpy()
        (out,) = session.run(None, {"rgb": rgb.numpy(), "depth": depth.numpy()})
        assert expected.max() - expected.min() > 0.1  # metres: a flat output would prove nothing
        np.testing.assert_allclose(out, expected, rtol=1e-4, atol=0)
    with pytest.raises(onnxruntime.capi.onnxruntime_pybind11_state.InvalidArgument, match="dimensions"):
        session.run(None, {"rgb": rgb[..., :-1].numpy(), "depth": depth[..., :-1].numpy()})


def test_dynamic_onnx_export_names_the_reason_and_the_fixed_size_way(tiny, tmp_path):
    pytest.importorskip("onnx")
    from dmzoo.export import export_onnx

    with pytest.raises(ValueError) as error:
        export_onnx(tiny, tmp_path / "prompt_da.onnx", dynamic=True)
    message = str(error.value)
    assert message.startswith("PromptDA cannot be exported with dynamic sizes: its patch grid is the input size "
                              "rounded by Python's round, which a dynamic ONNX export cannot translate")
    assert "export_onnx(model, path, example_size=(H, W), dynamic=False)" in message
    assert not (tmp_path / "prompt_da.onnx").exists()


@pytest.mark.slow
def test_torchscript_trace_matches_pytorch_at_the_example_size_and_keeps_its_grid(tmp_path, varied, rgbd,
                                                                                  monkeypatch):
    from dmzoo.export import export_torchscript

    with pytest.warns(UserWarning, match="PromptDA exports at a fixed input size"):
        path = export_torchscript(varied, tmp_path / "prompt_da.pt", example_size=(40, 52))
    loaded = torch.jit.load(str(path))
    rgb, depth = rgbd(n=1, h=40, w=52, seed=3)
    other_rgb, other_depth = rgbd(n=1, h=33, w=70, seed=4)
    with torch.no_grad():
        torch.testing.assert_close(loaded(rgb, depth), varied(rgb, depth).exp(), rtol=1e-5, atol=0)
        traced_other = loaded(other_rgb, other_depth)
        own_grid = varied(other_rgb, other_depth).exp()
        monkeypatch.setattr(type(varied), "network_size", lambda self, height, width: (42, 56))
        example_grid = varied(other_rgb, other_depth).exp()
    # At 33 x 70 the traced file runs on the example's grid (42, 56), not the input's own (28, 70).
    torch.testing.assert_close(traced_other, example_grid, rtol=1e-5, atol=0)
    assert not torch.allclose(traced_other, own_grid, rtol=1e-3, atol=0)
