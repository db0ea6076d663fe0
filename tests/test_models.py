"""The model zoo: registry, architecture facts from the paper and the authors' code (docs/models.md), shapes, errors and weights."""
import huggingface_hub.constants
import pytest
import timm
import torch

import dmzoo
from dmzoo.models import DMLRN

# docs/models.md: channels at strides 4, 8, 16, 32.
TAPS = {0: (24, 40, 112, 320), 1: (24, 40, 112, 320), 2: (24, 48, 120, 352),
        3: (32, 48, 136, 384), 4: (32, 56, 160, 448)}
# docs/models.md: parameter counts of the authors' implementation, millions.
AUTHORS_PARAMS = {"dm_lrn": (9.182, 11.688, 12.799, 15.711, 22.369),
                  "lrn": (4.126, 6.632, 7.743, 10.654, 17.313)}
NAMES = [f"{v}_b{b}" for v in ("lrn", "lrn_mask", "dm_lrn") for b in range(5)]


def test_registry_lists_the_paper_models_and_the_lite_ones():
    lite = [f"dm_lrn_lite_b{b}" for b in range(5)]
    comparison = ["huang2019", "msg_chn", "van_gansbeke2019"]  # the paper's comparison models
    assert dmzoo.list_models() == sorted(NAMES + lite + ["prompt_da_vits", "prompt_da_vitl"] + comparison)
    assert dmzoo.list_models("dm_lrn_b*") == [f"dm_lrn_b{b}" for b in range(5)]
    assert dmzoo.list_models("dm_lrn_lite_*") == lite


def test_an_unknown_model_is_refused_in_one_line_with_the_closest_name_or_the_choices():
    with pytest.raises(dmzoo.models.registry.ModelReferenceError) as refused:
        dmzoo.create_model("dm_lrn_b9")
    assert str(refused.value) == ("unknown model 'dm_lrn_b9'; did you mean 'dm_lrn_b4'? (dmzoo models lists the "
                                  "names, dmzoo models --pretrained the tags)")
    with pytest.raises(ValueError, match=r"^unknown model 'zzz'; registered models: dm_lrn_b0, .*, van_gansbeke2019; "
                                         r"pretrained tags: dmzoo models --pretrained; a file is a \.ckpt checkpoint "
                                         r"or an \.onnx graph$"):
        dmzoo.create_model("zzz")


@pytest.mark.parametrize("name", NAMES)
def test_every_model_runs_forward_and_backward(name, rgbd):
    torch.manual_seed(0)
    model = dmzoo.create_model(name)
    rgb, depth = rgbd(h=48, w=64)
    out = model(rgb, depth)
    assert out.shape == (2, 1, 48, 64)
    out.mean().backward()
    stem = model.encoder.stem.conv.weight  # the authors' 7x7 stem in front of the RGB stem
    assert stem.shape[:2] == (3, 5 if name.startswith("lrn_mask") else 4)
    assert stem.grad is not None and stem.grad.abs().sum() > 0
    head_grad = [p.grad for p in model.head.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in head_grad)


# The authors' taps: 1-based block counts over the flat block list.
AUTHORS_TAPS = {0: (3, 4, 9, 16), 1: (5, 8, 16, 23), 2: (5, 8, 16, 23), 3: (5, 8, 18, 26),
                4: (6, 10, 22, 32)}


@pytest.mark.parametrize("build", ["authors", "timm"])
@pytest.mark.parametrize("backbone", range(5))
def test_encoder_taps_match_design(backbone, build):
    model = dmzoo.create_model(f"lrn_b{backbone}", build=build)
    assert model.encoder.channels == TAPS[backbone]
    assert model.encoder.strides == (4, 8, 16, 32)
    if build == "authors":
        assert model.encoder.taps == AUTHORS_TAPS[backbone]
    feats = model.encoder(torch.zeros(1, 4, 64, 96))
    assert [tuple(f.shape[1:]) for f in feats] == [
        (c, 64 // s, 96 // s) for c, s in zip(TAPS[backbone], (4, 8, 16, 32))]


def test_b0_taps_differ_between_the_builds():
    # B0's stride-8 and 16 features come after the first block of their stage in the authors'
    # code, at the stage ends in timm's features_only.
    assert dmzoo.create_model("lrn_b0").encoder.taps == (3, 4, 9, 16)
    assert dmzoo.create_model("lrn_b0", build="timm").encoder.taps == (3, 5, 11, 16)


def test_authors_build_options():
    model = dmzoo.create_model("dm_lrn_b0")
    bns = [m for m in model.encoder.blocks.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert {(bn.eps, bn.momentum) for bn in bns} == {(1e-3, 0.01)}
    drops = [b.drop_path.drop_prob for s in model.encoder.blocks for b in s
             if hasattr(b.drop_path, "drop_prob")]
    assert drops[-1] == pytest.approx(0.2 * 15 / 16) and drops == sorted(drops)
    assert all(isinstance(f.act, torch.nn.ReLU) and f.align_corners for f in model.decoder.fuse)
    assert [p.conv.padding for p in model.modulation.projections] == [(0, 0)] * 6
    timm_build = dmzoo.create_model("dm_lrn_b0", build="timm", fuse_activation="relu")
    assert all(isinstance(f.act, torch.nn.ReLU) for f in timm_build.decoder.fuse)  # override wins
    assert [p.conv.padding for p in timm_build.modulation.projections] == [(1, 1)] * 6
    assert isinstance(timm_build.encoder.stem, torch.nn.Identity)


@pytest.mark.parametrize("build", ["authors", "timm"])
@pytest.mark.parametrize("variant", ["dm_lrn", "lrn"])
@pytest.mark.parametrize("backbone", range(5))
def test_parameter_counts_match_the_authors_implementation(variant, backbone, build):
    model = dmzoo.create_model(f"{variant}_b{backbone}", build=build)
    count = sum(p.numel() for p in model.parameters()) / 1e6
    if build == "authors":  # exactly the authors' count, to the thousand
        assert round(count, 3) == AUTHORS_PARAMS[variant][backbone]
    else:
        assert count == pytest.approx(AUTHORS_PARAMS[variant][backbone], rel=1e-3)


def test_decoder_structure_follows_the_paper():
    model = dmzoo.create_model("dm_lrn_b0")
    assert model.decoder.channels == (256, 128, 64, 32)
    assert [len(c.convs) for c in model.decoder.crp] == [4, 4, 4, 4]
    blocks = model.modulation.blocks
    assert len(blocks) == 6
    assert [b.spade1.norm.num_features for b in blocks] == [256, 128, 64, 32, 32, 16]
    assert [b.conv2.out_channels for b in blocks] == [256, 128, 64, 32, 16, 16]
    assert all(b.spade1.norm.affine is False for b in blocks)
    assert all(b.spade1.gamma.bias is None and b.spade1.beta.bias is None for b in blocks)
    enc = model.modulation.mask_encoder.net
    assert (enc[0].in_channels, enc[0].out_channels, enc[2].out_channels) == (1, 32, 64)
    assert enc[0].bias is not None and enc[2].bias is not None
    assert [p.conv.out_channels for p in model.modulation.projections] == [256, 128, 64, 32, 32, 16]


def test_spade_is_batchnorm_without_affine_then_modulation():
    from dmzoo.models import SPADE
    torch.manual_seed(0)
    spade = SPADE(8, 4).train()
    x, m = torch.randn(3, 8, 10, 12) * 3 + 1, torch.randn(3, 4, 5, 6)
    mu = x.mean(dim=(0, 2, 3), keepdim=True)
    sigma = x.var(dim=(0, 2, 3), unbiased=False, keepdim=True).add(spade.norm.eps).sqrt()
    m_up = torch.nn.functional.interpolate(m, size=(10, 12), mode="bilinear", align_corners=False)
    expected = (1 + spade.gamma(m_up)) * (x - mu) / sigma + spade.beta(m_up)
    torch.testing.assert_close(spade(x, m), expected, rtol=1e-5, atol=1e-5)


def test_mask_changes_dm_lrn_output_through_the_modulation_branch(rgbd):
    torch.manual_seed(0)
    rgb, depth = rgbd()
    full = torch.ones_like(depth)
    holes = full.clone()
    holes[..., :32, :] = 0
    outputs = {}
    for name in ("dm_lrn_b0", "lrn_b0"):
        model = dmzoo.create_model(name).eval()
        # The same normalised RGB-D input, only the mask differs.
        rgb_n, depth_n = model.normalize(rgb, depth, (depth > 0).float())
        with torch.no_grad():
            outputs[name] = [model.forward_normalized(rgb_n, depth_n, m) for m in (full, holes)]
    a, b = outputs["dm_lrn_b0"]
    assert (a - b).abs().max() > 1e-4
    # The plain LRN has no modulation branch and no mask input: the mask cannot reach it.
    torch.testing.assert_close(*outputs["lrn_b0"], rtol=0, atol=0)
    model = dmzoo.create_model("dm_lrn_b0")
    model(rgb, depth, holes).mean().backward()
    assert model.modulation.mask_encoder.net[0].weight.grad.abs().sum() > 0


def test_depth_normalisation_keeps_zeros_and_standardises_valid_depth():
    model = dmzoo.create_model("lrn_b0")
    rgb, depth = torch.full((1, 3, 2, 2), 0.5), torch.tensor([[[[0.0, 2.1489], [3.5768, 0.0]]]])
    rgb_n, depth_n = model.normalize(rgb, depth, (depth > 0).float())
    torch.testing.assert_close(depth_n, torch.tensor([[[[0.0, 0.0], [1.0, 0.0]]]]))
    torch.testing.assert_close(rgb_n[0, :, 0, 0], torch.tensor([(0.5 - 0.485) / 0.229,
                                                                (0.5 - 0.456) / 0.224,
                                                                (0.5 - 0.406) / 0.225]))


@pytest.mark.parametrize("size", [(228, 304), (256, 1216), (352, 1216), (480, 640)])
def test_output_has_the_input_size(size, rgbd):
    model = dmzoo.create_model("dm_lrn_b0").eval()
    rgb, depth = rgbd(n=1, h=size[0], w=size[1])
    with torch.no_grad():
        assert model(rgb, depth).shape == (1, 1, *size)


def test_lrn_head_handles_odd_sizes(rgbd):
    model = dmzoo.create_model("lrn_b0").eval()
    rgb, depth = rgbd(n=1, h=37, w=51)
    with torch.no_grad():
        assert model(rgb, depth).shape == (1, 1, 37, 51)


def test_predict_returns_metres(rgbd):
    model = dmzoo.create_model("lrn_b0").eval()
    rgb, depth = rgbd(n=1)
    torch.testing.assert_close(model.predict(rgb, depth), model(rgb, depth).exp())
    # Median alignment: the prediction's median over valid sensor pixels becomes the sensor's,
    # by one factor on the whole image.
    aligned = model.predict(rgb, depth, align_median=True)
    valid = depth > 0
    assert float(aligned[valid].median()) == pytest.approx(float(depth[valid].median()), rel=1e-3)
    ratio = aligned / model.predict(rgb, depth)
    torch.testing.assert_close(ratio, torch.full_like(ratio, float(ratio.mean())), rtol=1e-4, atol=0)


@pytest.mark.parametrize("rgb_shape,depth_shape,message", [
    ((2, 4, 32, 32), (2, 1, 32, 32), r"rgb must be N x 3 x H x W"),
    ((2, 3, 32, 32), (2, 2, 32, 32), r"depth must be N x 1 x H x W"),
    ((2, 3, 32, 32), (3, 1, 32, 32), r"batch mismatch: rgb has 2 images, depth has 3"),
    ((2, 3, 32, 32), (2, 1, 32, 16), r"size mismatch"),
    ((32, 32, 3), (2, 1, 32, 32), r"rgb must be N x 3 x H x W"),
])
def test_bad_shapes_raise_clear_errors(rgb_shape, depth_shape, message):
    model = dmzoo.create_model("lrn_b0")
    with pytest.raises(ValueError, match=message):
        model(torch.rand(rgb_shape), torch.rand(depth_shape))


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_depth_is_rejected(bad, rgbd):
    model = dmzoo.create_model("lrn_b0")
    rgb, depth = rgbd(n=1, h=32, w=32)
    depth[0, 0, 3, 4] = bad
    with pytest.raises(ValueError, match="1 non-finite values.*mark missing readings with 0"):
        model(rgb, depth)


def test_pretrained_file_is_loaded_and_stem_adapted(tmp_path):
    torch.manual_seed(1)
    reference = timm.create_model("efficientnet_b0")
    path = tmp_path / "efficientnet_b0.pth"
    torch.save(reference.state_dict(), path)
    for name, chans in (("dm_lrn_b0", 4), ("lrn_mask_b0", 5)):
        model = dmzoo.create_model(name, pretrained=str(path), build="timm")
        stem = model.encoder.conv_stem.weight
        w = reference.conv_stem.weight
        # timm adapts a 3-channel stem by repeating the RGB filters and rescaling by 3 / in_chans.
        expected = w.repeat(1, 2, 1, 1)[:, :chans] * (3 / chans)
        torch.testing.assert_close(stem, expected)
        torch.testing.assert_close(model.encoder.blocks[3][0].conv_pw.weight,
                                   reference.blocks[3][0].conv_pw.weight)


def test_authors_build_takes_the_tf_ported_imagenet_weights_unchanged(tmp_path):
    torch.manual_seed(2)
    reference = timm.create_model("tf_efficientnet_b0")
    path = tmp_path / "tf_efficientnet_b0.pth"
    torch.save(reference.state_dict(), path)
    model = dmzoo.create_model("dm_lrn_b0", pretrained=str(path))
    torch.testing.assert_close(model.encoder.conv_stem.weight, reference.conv_stem.weight)
    torch.testing.assert_close(model.encoder.blocks[6][0].conv_pwl.weight,
                               reference.blocks[6][0].conv_pwl.weight)
    with pytest.raises(ValueError, match="is not a timm state dict of 'tf_efficientnet_b4'"):
        dmzoo.create_model("dm_lrn_b4", pretrained=str(path))


def test_missing_pretrained_file_says_what_to_pass(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"does not exist; pass EfficientNet-PyTorch's ImageNet "
                                                r"file of B0 \(efficientnet-b0-355c32eb.pth.*or the path of a "
                                                "timm state dict"):
        dmzoo.create_model("dm_lrn_b0", pretrained=str(tmp_path / "nope.pth"))


def test_offline_hub_download_explains_the_file_option(monkeypatch):
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", "/nonexistent-dmzoo-hf-home")
    for kwargs in ({"pretrained": True, "build": "timm"}, {"pretrained": "timm"},
                   {"pretrained": "timm:tf_efficientnet_b0.in1k"}):
        with pytest.raises(RuntimeError, match=r"could not download timm's ImageNet weights "
                                               r"'\w+_b0(.in1k)?'.*pass a local timm state dict instead.*pretrained="):
            dmzoo.create_model("lrn_b0", **kwargs)


def test_model_kwargs_reach_the_model():
    model = dmzoo.create_model("dm_lrn_b1", decoder_width=128, depth_mean=1.0)
    assert isinstance(model, DMLRN) and model.decoder.channels == (128, 64, 32, 16)
    assert model.depth_mean == 1.0


def test_lite_modulation_is_separable_at_half_resolution_and_cheaper(rgbd):
    lite = dmzoo.create_model("dm_lrn_lite_b0")
    assert lite.modulation.mask_encoder.stride == 2
    assert all(b.mask_depthwise.groups == b.mask_depthwise.in_channels for b in lite.modulation.blocks)
    assert all(b.spade1.gamma.kernel_size == (1, 1) for b in lite.modulation.blocks)
    flops = {name: dmzoo.create_model(name).forward_gflop((64, 80)) for name in ("dm_lrn_b0", "dm_lrn_lite_b0")}
    assert flops["dm_lrn_lite_b0"] < 0.6 * flops["dm_lrn_b0"]
    rgb, depth = rgbd(h=37, w=51)
    out = lite(rgb, depth)
    assert out.shape == (2, 1, 37, 51)
    out.mean().backward()
    assert lite.modulation.blocks[5].mask_depthwise.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("name,gflop", [("dm_lrn_b0", 13.1), ("lrn_b0", 2.7), ("dm_lrn_b4", 16.7), ("lrn_b4", 6.3)])
def test_forward_gflop_per_256x320_image_is_the_published_count(name, gflop):
    model = dmzoo.create_model(name).train()
    assert model.forward_gflop() == pytest.approx(gflop, abs=0.05)
    assert model.training  # the count runs in eval mode and restores the mode


def test_compiled_models_take_the_authors_projection_path_and_exported_graphs_the_padded_one():
    from dmzoo.ops import in_export, in_graph

    seen = {}

    def probe(x, key):
        seen[key] = (in_graph(), in_export())
        return x + 1

    probe(torch.ones(1), "eager")
    torch.compile(lambda x: probe(x, "compile"), backend="eager")(torch.ones(1))
    torch.jit.trace(lambda x: probe(x, "trace"), torch.ones(1), check_trace=False)
    assert seen == {"eager": (False, False), "compile": (True, False), "trace": (True, True)}


@pytest.mark.parametrize("build,expected", [("authors", (12, 4)), ("timm", (16, 0))])
def test_depthwise_layers_compute_in_fp32_under_cpu_autocast(build, expected):
    from torch.nn.functional import conv2d

    from dmzoo.models.encoder import CPUAutocastFP32, DepthwiseConv2d, TFSameConv2d, TFSameDepthwiseConv2d

    encoder = dmzoo.create_model("dm_lrn_b0", build=build).encoder
    layers = [m for m in encoder.modules() if isinstance(m, torch.nn.Conv2d) and 1 < m.groups == m.in_channels]
    counts = (sum(type(m) is DepthwiseConv2d for m in layers), sum(type(m) is TFSameDepthwiseConv2d for m in layers))
    assert counts == expected and sum(counts) == len(layers) == 16  # one in each of B0's 16 blocks
    torch.manual_seed(0)
    for layer in (layers[0], next(m for m in layers if m.stride == (2, 2))):
        x = torch.randn(2, layer.in_channels, 11, 13).to(torch.bfloat16).requires_grad_(True)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = layer(x)
        assert out.dtype == torch.bfloat16
        with torch.no_grad():
            fp32 = super(CPUAutocastFP32, layer).forward(x.float())  # the layer's own convolution in fp32
        assert torch.equal(out, fp32.to(torch.bfloat16))  # computed in fp32, rounded once
        if not isinstance(layer, TFSameConv2d):
            assert torch.equal(fp32, conv2d(x.float(), layer.weight, None, layer.stride, layer.padding, 1, layer.groups))
        out.float().square().sum().backward()
        assert layer.weight.grad.dtype == torch.float32 and x.grad.dtype == torch.bfloat16
        assert layer.weight.grad.abs().sum() > 0
        with torch.no_grad():  # outside autocast: the plain convolution, in the input's dtype
            assert torch.equal(layer(x.float()), fp32)


@pytest.mark.parametrize("channels_last", [True, False])
def test_depthwise_weight_gradients_from_3x3_blocks_equal_the_plain_convolutions(channels_last):
    """The 5 x 5 depthwise layers of the authors' B0 (stride 1 and TF-padded stride 2) and a
    7 x 7 one with a bias: output and every gradient as the plain F.conv2d's; large maps keep
    oneDNN's weight gradient."""
    from torch.nn.functional import conv2d, pad

    from dmzoo.models.encoder import DepthwiseConv2d, TFSameDepthwiseConv2d, same_padding

    encoder = dmzoo.create_model("dm_lrn_b0").encoder
    fives = [m for m in encoder.modules() if isinstance(m, (DepthwiseConv2d, TFSameDepthwiseConv2d))
             and m.kernel_size == (5, 5)]
    layers = [next(m for m in fives if m.stride == (1, 1)), next(m for m in fives if m.stride == (2, 2)),
              DepthwiseConv2d(6, 6, 7, padding=3, groups=6, bias=True)]
    assert isinstance(layers[1], TFSameDepthwiseConv2d)
    layout = torch.channels_last if channels_last else torch.contiguous_format
    torch.manual_seed(0)
    for layer in layers:
        layer.to(memory_format=layout)
        x = torch.randn(2, layer.in_channels, 11, 14).contiguous(memory_format=layout).requires_grad_(True)
        out = layer(x)
        assert type(out.grad_fn).__name__ == "_DepthwiseConv2d3x3WeightGradBackward"
        grad = torch.randn_like(out)
        got = torch.autograd.grad(out, [x, layer.weight] + ([layer.bias] if layer.bias is not None else []), grad)
        (kh, kw), (sh, sw) = layer.kernel_size, layer.stride
        if isinstance(layer, TFSameDepthwiseConv2d):
            ph, pw = same_padding(11, kh, sh), same_padding(14, kw, sw)
            padded = pad(x, (pw // 2, pw - pw // 2, ph // 2, ph - ph // 2))
        else:
            padded = pad(x, (layer.padding[1],) * 2 + (layer.padding[0],) * 2)
        ref = conv2d(padded, layer.weight, layer.bias, layer.stride, 0, 1, layer.groups)
        expected = torch.autograd.grad(ref, [x, layer.weight] + ([layer.bias] if layer.bias is not None else []), grad)
        torch.testing.assert_close(out, ref, rtol=1e-6, atol=1e-6)
        for g, e in zip(got, expected):
            assert g.shape == e.shape
            torch.testing.assert_close(g, e, rtol=1e-5, atol=5e-5)  # sums of ~300 products of order 1
        with torch.no_grad():  # without gradients: the plain convolution
            assert torch.equal(layer(x), ref.detach())
    big = torch.randn(1, 6, 24, 24).contiguous(memory_format=layout)  # 576 output pixels: oneDNN's
    assert type(layers[2](big).grad_fn).__name__ == "ConvolutionBackward0"


@pytest.mark.parametrize("shape,channels_last", [((2, 3, 67, 83), False), ((2, 5, 64, 96), True)])
def test_shared_bilinear_downsamples_have_the_separate_resizes_values_and_gradients(shape, channels_last):
    from torch.nn.functional import interpolate

    from dmzoo.models.modulation import bilinear_downsamples

    torch.manual_seed(0)
    x = torch.randn(shape, dtype=torch.float64)
    x = x.contiguous(memory_format=torch.channels_last if channels_last else torch.contiguous_format)
    x.requires_grad_(True)
    strides = [16, 8, 4, 2]
    shared = bilinear_downsamples(x, strides)
    separate = [interpolate(x, scale_factor=1 / s, mode="bilinear", align_corners=False) for s in strides]
    grads = [torch.randn_like(r) for r in separate]
    for a, b in zip(shared, separate):
        assert torch.equal(a, b)
    got, = torch.autograd.grad(shared, x, grads)
    want, = torch.autograd.grad(separate, x, grads)
    torch.testing.assert_close(got, want, rtol=1e-13, atol=1e-13)
    assert got.is_contiguous(memory_format=torch.channels_last) == channels_last
    # Unused outputs contribute nothing; odd strides are refused.
    only_first, = torch.autograd.grad(bilinear_downsamples(x, strides)[0], x, grads[0])
    torch.testing.assert_close(only_first, torch.autograd.grad(separate[0], x, grads[0])[0])
    with pytest.raises(ValueError, match="even strides"):
        bilinear_downsamples(x, [3])


def test_dm_lrn_gradients_are_those_of_separate_mask_resizes(rgbd):
    rgb, depth = rgbd(h=96, w=128, seed=0)
    grads = []
    for shared in (True, False):
        torch.manual_seed(0)
        model = dmzoo.create_model("dm_lrn_b0", drop_path_rate=0.0).double()
        if not shared:
            model.modulation.resized_mask_features = lambda features: [None] * 6
        model(rgb.double(), depth.double()).square().mean().backward()
        grads.append(torch.cat([p.grad.flatten() for p in model.modulation.parameters()]))
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-10, atol=1e-12)
