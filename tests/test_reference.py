"""Every entry point takes every kind of model reference (dmzoo.reference): the same model, or one line saying why not."""
import sys
import types
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from PIL import Image

import dmzoo
from dmzoo import DepthCompletionSystem
from dmzoo.export import as_exportable, export_model, load_for_export
from dmzoo.inference import complete, load_module, predict_folder
from dmzoo.ops import align_median_log_depth
from dmzoo.recipes import zoo_compare
from dmzoo.reference import (ModelDownloadError, ModelReferenceError, lightning_arguments, load_network, load_system,
                             parse_reference)
from dmzoo.runtimes import CompletionSession, installed_runtimes, session_for

KINDS = ("name", "tag", "checkpoint", "graph", "system", "network")
#: The seed each in-memory or random model is drawn with (the name's: reseeded before each call).
SEEDS = {"name": 3, "system": 1, "network": 2}
HEIGHT, WIDTH = 16, 24
GRAPH_RUNTIME = "onnxruntime"
#: Units per metre of predict_folder's PNG: the released B0 predicts up to 490 m on this random frame.
PNG_SCALE = 100.0
B0_URL = "https://github.com/saic-vul/saic_depth_completion/releases/download/v1.0/dm-lrn_b0.pth"


def frame() -> tuple[np.ndarray, np.ndarray]:
    generator = np.random.default_rng(0)
    rgb = generator.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    depth = generator.uniform(0.5, 4.0, (HEIGHT, WIDTH)) * (generator.random((HEIGHT, WIDTH)) < 0.5)
    return rgb, depth.astype(np.float32)


def tensors(rgb: np.ndarray, depth: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255, torch.from_numpy(depth)[None, None]


def direct(network: torch.nn.Module, rgb: np.ndarray, depth: np.ndarray, align: bool) -> np.ndarray:
    """The completion of the frame computed by hand from the network."""
    rgb_t, depth_t = tensors(rgb, depth)
    with torch.no_grad():
        log_depth = network.eval()(rgb_t, depth_t)
        return (align_median_log_depth(log_depth, depth_t) if align else log_depth).exp()[0, 0].numpy()


def write_plus_one_graph(path):
    """An ONNX graph of the exported interface (``rgb``, ``depth`` -> ``completed_depth``): depth + 1 m."""
    import onnx
    from onnx import TensorProto, helper

    shape = lambda channels: ["batch", channels, "height", "width"]  # noqa: E731
    graph = helper.make_graph([helper.make_node("Add", ["depth", "one"], ["completed_depth"])], "plus_one",
                              [helper.make_tensor_value_info("rgb", TensorProto.FLOAT, shape(3)),
                               helper.make_tensor_value_info("depth", TensorProto.FLOAT, shape(1))],
                              [helper.make_tensor_value_info("completed_depth", TensorProto.FLOAT, shape(1))],
                              [helper.make_tensor("one", TensorProto.FLOAT, [], [1.0])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 9
    onnx.save(model, str(path))
    return path


#: Each kind's completion of frame() (its network is the same in every test).
COMPLETIONS: dict[str, np.ndarray] = {}


@dataclass
class Case:
    """One kind of reference: the reference, the network it stands for (None for the graph) and its alignment."""

    kind: str
    reference: object
    network: torch.nn.Module | None
    align: bool

    def expected(self) -> np.ndarray:
        """The completion of :func:`frame` that the reference stands for, computed once per kind."""
        if self.kind not in COMPLETIONS:
            rgb, depth = frame()
            COMPLETIONS[self.kind] = depth + 1 if self.network is None else direct(self.network, rgb, depth, self.align)
        return COMPLETIONS[self.kind]

    @property
    def runtime(self) -> str | None:
        return GRAPH_RUNTIME if self.kind == "graph" else None


def network_of_checkpoint(path) -> torch.nn.Module:
    network = dmzoo.create_model("dm_lrn_b0")
    state = torch.load(path, weights_only=True)["state_dict"]
    network.load_state_dict({key.removeprefix("model."): value for key, value in state.items()
                             if key.startswith("model.")})
    return network


@pytest.fixture
def case(request, tmp_path, random_b0_checkpoint):
    kind = request.param
    if kind == "tag":
        planted = request.getfixturevalue("planted_cache")
        return Case(kind, "dm_lrn_b0.mp3d", dmzoo.create_model("dm_lrn_b0", checkpoint_path=planted), False)
    if kind == "checkpoint":
        return Case(kind, random_b0_checkpoint, network_of_checkpoint(random_b0_checkpoint), False)
    if kind == "graph":
        assert GRAPH_RUNTIME in installed_runtimes(), "make install installs the onnx extra"
        return Case(kind, write_plus_one_graph(tmp_path / "plus_one.onnx"), None, False)
    torch.manual_seed(SEEDS[kind])
    if kind == "system":
        system = DepthCompletionSystem(model="dm_lrn_b0", align_median=True).eval()
        return Case(kind, system, system.model, True)
    network = dmzoo.create_model("dm_lrn_b0")
    if kind == "name":
        return Case(kind, "dm_lrn_b0", network, False)
    return Case(kind, network, network, False)


# ------------------------------------------------------------------------- the entry points
def via_create_model(case, rgb, depth, tmp_path):
    return direct(dmzoo.create_model(case.reference, pretrained=case.kind == "tag"), rgb, depth, False)


def via_load_module(case, rgb, depth, tmp_path):
    system = load_module(case.reference)
    return direct(system.model, rgb, depth, bool(system.hparams.align_median))


def via_load_network(case, rgb, depth, tmp_path):
    network, align = load_network(case.reference)
    return direct(network, rgb, depth, align)


def via_complete(case, rgb, depth, tmp_path):
    return complete(rgb, depth, case.reference, runtime=case.runtime)


def via_session(case, rgb, depth, tmp_path):
    return CompletionSession(case.reference, case.runtime).complete(rgb, depth)


def via_session_for(case, rgb, depth, tmp_path):
    return session_for(case.reference, case.runtime).complete(rgb, depth)


def via_predict_folder(case, rgb, depth, tmp_path):
    (tmp_path / "in" / "rgb").mkdir(parents=True)
    (tmp_path / "in" / "depth").mkdir()
    Image.fromarray(rgb).save(tmp_path / "in" / "rgb" / "a.png")
    np.save(tmp_path / "in" / "depth" / "a.npy", depth)
    report = predict_folder(case.reference, tmp_path / "in", tmp_path / "out", png_scale=PNG_SCALE,
                            runtime=case.runtime)
    assert report.written == ["a"]
    return np.asarray(Image.open(tmp_path / "out" / "a_depth.png")).astype(np.float32) / PNG_SCALE


def via_as_exportable(case, rgb, depth, tmp_path):
    with torch.no_grad():
        return as_exportable(case.reference)(*tensors(rgb, depth))[0, 0].numpy()


def via_load_for_export(case, rgb, depth, tmp_path):
    with torch.no_grad():
        return load_for_export(case.reference)(*tensors(rgb, depth))[0, 0].numpy()


def via_zoo_compare(case, rgb, depth, tmp_path):
    with torch.no_grad():
        return zoo_compare.resolve_model(str(case.reference)).complete(*tensors(rgb, depth))[0, 0].numpy()


ENTRY_POINTS = {"create_model": via_create_model, "load_module": via_load_module, "load_network": via_load_network,
                "complete": via_complete, "CompletionSession": via_session, "session_for": via_session_for,
                "predict_folder": via_predict_folder, "as_exportable": via_as_exportable,
                "load_for_export": via_load_for_export, "zoo_compare": via_zoo_compare}
#: The command-line recipe takes text: no model in memory.
PAIRS = [(entry, kind) for entry in ENTRY_POINTS for kind in KINDS
         if not (entry == "zoo_compare" and kind in ("system", "network"))]


def graph_refused(path, purpose):
    return (f"{path} is an exported ONNX graph, and {purpose} needs a torch model: pass the .ckpt checkpoint it was "
            "exported from, a registered name or a pretrained tag (a graph runs in dmzoo.runtimes.CompletionSession "
            "with runtime='onnxruntime' or 'openvino')")


def refusal(entry, case):
    """The one-line error of ``entry`` for ``case``, or None where it takes the reference."""
    built = ("create_model builds a network from a name, a tag or a .ckpt file; the {} given is built already (a "
             "DepthCompletionSystem's network is its .model)")
    purposes = {"create_model": "create_model", "load_module": "load_system", "load_network": "load_network",
                "as_exportable": "export", "load_for_export": "export", "zoo_compare": "zoo_compare"}
    if case.kind == "graph" and entry in purposes:
        return graph_refused(case.reference, purposes[entry])
    if entry == "create_model" and case.kind in ("system", "network"):
        return built.format(type(case.reference).__name__)
    if entry == "load_module" and case.kind == "network":
        return ("the DMLRN in memory has no DepthCompletionSystem around it; pass the system, or take the network as "
                "it is with dmzoo.reference.load_network")
    return None


@pytest.mark.parametrize("entry, case", PAIRS, indirect=["case"])
def test_every_entry_point_takes_every_kind_of_reference(entry, case, tmp_path, request):
    rgb, depth = frame()
    expected = case.expected()
    if entry == "zoo_compare" and case.kind == "name":  # the recipe's name stands for its first tag
        released = request.getfixturevalue("planted_cache")
        expected = direct(dmzoo.create_model("dm_lrn_b0", checkpoint_path=released), rgb, depth, False)
    message = refusal(entry, case)
    if case.kind == "name":  # a name is random weights: drawn as the expected network was
        torch.manual_seed(SEEDS["name"])
    if message is not None:
        with pytest.raises(ModelReferenceError) as refused:
            ENTRY_POINTS[entry](case, rgb, depth, tmp_path)
        assert str(refused.value) == message
        return
    got = ENTRY_POINTS[entry](case, rgb, depth, tmp_path)
    assert got.shape == (HEIGHT, WIDTH)
    if entry == "predict_folder":  # centimetres in a 16-bit PNG
        np.testing.assert_allclose(got, np.rint(expected * PNG_SCALE) / PNG_SCALE, atol=1.01 / PNG_SCALE)
    else:
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------- what is refused
MISSING = ("checkpoint 'missing.ckpt' does not exist; pass the .ckpt file written by `dmzoo fit` (e.g. "
           "<default_root_dir>/checkpoints/last.ckpt), a registered name or a pretrained tag (dmzoo models "
           "[--pretrained])")


@pytest.mark.parametrize("reference, message", [
    ("missing.ckpt", MISSING),
    ("missing.onnx", "graph 'missing.onnx' does not exist; pass the .onnx file written by `dmzoo export`, a registered "
                     "name or a pretrained tag (dmzoo models [--pretrained])"),
    ("dm_lrn_b9.mp3d", "unknown model 'dm_lrn_b9.mp3d'; did you mean 'dm_lrn_b4.mp3d'? (dmzoo models lists the names, "
                       "dmzoo models --pretrained the tags)"),
    ("dm_lrn_b0.kitti", "unknown pretrained tag 'dm_lrn_b0.kitti'; tags of dm_lrn_b0: dm_lrn_b0.mp3d"),
    ("weights.pth", "'weights.pth' is neither a dmzoo checkpoint (.ckpt) nor an exported graph (.onnx); weights of a "
                    "registered model in another format load with dmzoo.create_model(NAME, "
                    "checkpoint_path='weights.pth')"),
    ("run", "'run' is a folder; pass the .ckpt file inside it (for a training run: <run>/checkpoints/last.ckpt)"),
    (3, "a int is not a model reference; pass a registered name, a pretrained tag, a .ckpt checkpoint, an .onnx graph, "
        "a DepthCompletionSystem or a dmzoo network (DepthCompletionNet)"),
])
def test_a_reference_that_names_nothing_is_refused_in_one_line_before_anything_loads(reference, message, tmp_path,
                                                                                     monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "weights.pth").write_bytes(b"weights")
    (tmp_path / "run").mkdir()
    with pytest.raises(ModelReferenceError) as refused:
        parse_reference(reference)
    assert str(refused.value) == message


@pytest.mark.parametrize("entry", ENTRY_POINTS)
def test_every_entry_point_refuses_a_missing_checkpoint_with_the_same_line(entry, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ModelReferenceError) as refused:
        ENTRY_POINTS[entry](Case("checkpoint", "missing.ckpt", None, False), *frame(), tmp_path)
    expected = f"--models 'missing.ckpt': {MISSING}; or nearest_fill, or MODEL=FILE" if entry == "zoo_compare" \
        else MISSING
    assert str(refused.value) == expected


def test_the_kinds_are_told_apart_without_loading(random_b0_checkpoint, tmp_path):
    graph = write_plus_one_graph(tmp_path / "m.onnx")
    torch.manual_seed(0)
    network = dmzoo.create_model("lrn_b0")
    system = DepthCompletionSystem(model="lrn_b0")
    found = [parse_reference(reference) for reference in
             ("lrn_b0", "prompt_da_vits.hf", random_b0_checkpoint, str(graph), system, network)]
    assert [(r.kind, r.path) for r in found] == [("name", None), ("tag", None), ("checkpoint", random_b0_checkpoint),
                                                 ("graph", graph), ("system", None), ("network", None)]
    assert [r.label for r in found[-2:]] == ["the DepthCompletionSystem in memory", "the DMLRN in memory"]
    assert parse_reference(found[2]) is found[2]
    assert load_module is load_system  # the earlier public name
    assert issubclass(ModelReferenceError, ValueError)  # what callers of the earlier errors caught


def test_export_model_refuses_a_graph_before_exporting(tmp_path):
    graph = write_plus_one_graph(tmp_path / "m.onnx")
    with pytest.raises(ModelReferenceError) as refused:
        export_model(graph, tmp_path / "again.onnx")
    assert str(refused.value) == graph_refused(graph, "export")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.onnx"]


# ---------------------------------------------------------------------------------- offline
@pytest.fixture
def offline(monkeypatch, tmp_path):
    """An empty torch hub cache, every download failing; returns the hub folder."""
    def no_network(url, dst, **kwargs):
        raise OSError(f"no network in this test (asked for {url})")

    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    monkeypatch.setattr(torch.hub, "download_url_to_file", no_network)
    return tmp_path / "hub"


@pytest.mark.parametrize("entry", ENTRY_POINTS)
def test_offline_a_tag_fails_in_one_line_naming_its_url_at_every_entry_point(entry, offline, tmp_path):
    with pytest.raises(ModelDownloadError) as refused:
        ENTRY_POINTS[entry](Case("tag", "dm_lrn_b0.mp3d", None, False), *frame(), tmp_path)
    assert str(refused.value) == (
        f"dm_lrn_b0.mp3d: could not download the dm_lrn_b0.mp3d weights from {B0_URL} (OSError: no network in this "
        f"test (asked for {B0_URL})). Download that file by other means and pass it: dmzoo.create_model('dm_lrn_b0', "
        f"checkpoint_path='dm-lrn_b0.pth'), or put it at {offline}/checkpoints/dmzoo_dm-lrn_b0.pth")
    assert isinstance(refused.value, RuntimeError)  # as the download failures were
    assert list((offline / "checkpoints").iterdir()) == []


HUB_ID = "depth-anything/prompt-depth-anything-vits-hf"
#: What transformers 5 says when the hub cannot be reached: two lines.
HUB_OFFLINE = ("We couldn't connect to 'https://huggingface.co' to load the files, and couldn't find them in the cached "
               "files.\nCheck your internet connection or see how to run the library in offline mode at "
               "'https://huggingface.co/docs/transformers/installation#offline-mode'.")


@pytest.mark.parametrize("entry", ["create_model", "load_module", "complete", "as_exportable"])
def test_offline_a_hub_tag_fails_in_one_line_naming_the_hub_id(entry, monkeypatch, tmp_path):
    import transformers

    def unreachable(*args, **kwargs):
        raise OSError(HUB_OFFLINE)

    monkeypatch.setattr(transformers.PromptDepthAnythingForDepthEstimation, "from_pretrained", unreachable)
    with pytest.raises(ModelDownloadError) as refused:
        ENTRY_POINTS[entry](Case("tag", "prompt_da_vits.hf", None, False), *frame(), tmp_path)
    assert str(refused.value) == (
        f"prompt_da_vits.hf: could not load PromptDA weights '{HUB_ID}' (OSError: {' '.join(HUB_OFFLINE.split())}). "
        f"Online, the authors' checkpoints are the hub ids '{HUB_ID}' and "
        "'depth-anything/prompt-depth-anything-vitl-hf'. Offline, download one elsewhere (huggingface-cli download "
        f"{HUB_ID} --local-dir promptda) and pass the folder, or its model.safetensors file: "
        "dmzoo.create_model('prompt_da_vits', pretrained='promptda')")


def test_with_hf_hub_offline_a_hub_tag_fails_in_one_line(monkeypatch):
    import huggingface_hub
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(ModelDownloadError) as refused:
        load_module("prompt_da_vits.hf")
    message = str(refused.value)
    assert "\n" not in message and message.startswith(f"prompt_da_vits.hf: could not load PromptDA weights '{HUB_ID}' "
                                                      "(OSError: ")
    assert f"(huggingface-cli download {HUB_ID} --local-dir promptda)" in message


def test_offline_a_drive_tag_fails_in_one_line_naming_its_url(offline, monkeypatch, tmp_path):
    def unreachable(**kwargs):
        raise ConnectionError("Failed to resolve 'drive.google.com'")

    monkeypatch.setitem(sys.modules, "gdown", types.SimpleNamespace(download=unreachable))
    url = "https://drive.google.com/file/d/15u4MP3y4MtTk2ile-bwX8Ff2qdufCgxf"
    for entry in ("create_model", "complete"):
        with pytest.raises(ModelDownloadError) as refused:
            ENTRY_POINTS[entry](Case("tag", "msg_chn.kitti", None, False), *frame(), tmp_path)
        assert str(refused.value) == (
            f"msg_chn.kitti: could not download the msg_chn.kitti weights (final.pth.tar) from {url} (ConnectionError: "
            "Failed to resolve 'drive.google.com'). Download that file by other means and pass it: "
            f"dmzoo.create_model('msg_chn', checkpoint_path=<the file final.pth.tar of {url}>), or put it at "
            f"{offline}/checkpoints/dmzoo_msg_chn.kitti.pth")


# ------------------------------------------------------------------- sessions and the command line
def test_auto_runs_a_name_or_a_tag_on_pytorch_and_a_file_is_loaded_once(monkeypatch, planted_cache,
                                                                        random_b0_checkpoint):
    monkeypatch.delenv("DMZOO_RUNTIME", raising=False)
    assert CompletionSession("lrn_b0").runtime == CompletionSession("dm_lrn_b0.mp3d").runtime == "torch"
    monkeypatch.setenv("DMZOO_RUNTIME", "torch")
    assert session_for(random_b0_checkpoint) is session_for(str(random_b0_checkpoint))
    assert session_for("lrn_b0") is not session_for("lrn_b0")


def test_complete_checks_a_frame_once(monkeypatch):
    import dmzoo.runtimes

    prepared = []
    check = dmzoo.runtimes.prepared_depth
    monkeypatch.setattr(dmzoo.runtimes, "prepared_depth", lambda *args: prepared.append(args) or check(*args))
    torch.manual_seed(0)
    network = dmzoo.create_model("lrn_b0")
    rgb, depth = frame()
    millimetres = np.rint(depth * 1000).astype(np.uint16)
    got = complete(rgb, millimetres, network, depth_scale=1000)
    assert len(prepared) == 1
    np.testing.assert_allclose(got, direct(network, rgb, millimetres / np.float32(1000), False), rtol=1e-5)


@pytest.mark.parametrize("case", KINDS, indirect=True)
def test_lightning_arguments_stand_for_the_reference(case):
    if case.kind == "graph":
        message = graph_refused(case.reference, "dmzoo fit, validate and test")
    elif case.kind in ("system", "network"):
        message = (f"the {type(case.reference).__name__} in memory cannot be a command-line argument; pass a "
                   "registered name, a pretrained tag or a .ckpt file")
    else:
        expected = {"name": ["--model.model", "dm_lrn_b0"],
                    "tag": ["--model.model", "dm_lrn_b0.mp3d", "--model.pretrained", "true"],
                    "checkpoint": ["--model.model", "dm_lrn_b0", "--model.init_weights", str(case.reference),
                                   "--model.align_median", "false"]}
        assert lightning_arguments(case.reference) == expected[case.kind]
        return
    with pytest.raises(ModelReferenceError) as refused:
        lightning_arguments(case.reference)
    assert str(refused.value) == message


def test_lightning_arguments_of_a_checkpoint_build_its_model(tmp_path):
    from jsonargparse import ArgumentParser

    torch.manual_seed(0)
    saved = DepthCompletionSystem(model="lrn_b0", align_median=True, model_kwargs={"decoder_width": 32})
    path = tmp_path / "run.ckpt"
    torch.save({"state_dict": saved.state_dict(), "hyper_parameters": dict(saved.hparams),
                "pytorch-lightning_version": "2.6.0"}, path)
    arguments = lightning_arguments(path)
    assert arguments == ["--model.model", "lrn_b0", "--model.init_weights", str(path), "--model.align_median", "true",
                         "--model.model_kwargs", '{"decoder_width": 32}']
    parser = ArgumentParser(exit_on_error=False)
    parser.add_class_arguments(DepthCompletionSystem, "model")
    built = parser.instantiate(parser.parse_args(arguments)).model
    assert built.hparams.align_median and built.hparams.model_kwargs == {"decoder_width": 32}
    state = built.model.state_dict()
    assert all(torch.equal(value, state[key]) for key, value in saved.model.state_dict().items())



def test_the_system_takes_names_and_tags_and_says_how_to_start_from_a_file(random_b0_checkpoint):
    """A file as ``model`` would be stored in the saved settings and needed again at every load."""
    for path in (random_b0_checkpoint, random_b0_checkpoint.with_suffix(".onnx")):
        with pytest.raises(ValueError, match=r"^model takes a registered name or a pretrained tag, and .* is a "
                                             r"file: start from a checkpoint's weights with init_weights=FILE"):
            DepthCompletionSystem(model=str(path))


def test_a_registered_name_warns_that_its_weights_are_random():
    with pytest.warns(UserWarning, match=r"^lrn_b0 is a registered name, so its weights are random; for trained "
                                         r"weights pass a pretrained tag \(lrn_b0\.mp3d\) or a checkpoint$"):
        load_system("lrn_b0")
    with pytest.warns(UserWarning, match=r"dm_lrn_lite_b0 .* random; for trained weights pass a checkpoint of dmzoo fit$"):
        load_system("dm_lrn_lite_b0")
