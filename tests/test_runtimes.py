"""The runtimes of dmzoo.runtimes compute PyTorch's function; `auto`, the export cache, int8."""
import errno
import logging
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

import dmzoo
from dmzoo import DepthCompletionSystem
from dmzoo.cli import main
from dmzoo.inference import complete
from dmzoo.runtimes import (AUTO_ORDER, GRAPH_REVISION, CompletionSession, _calibration_frames, cached_onnx,
                            file_sha256, _same_outputs, installed_runtimes, ordinary_graph, quantize_int8, resolve_runtime,
                            runtime_version)

EXPORTED = [name for name in ("onnxruntime", "openvino") if name in installed_runtimes()]
# Batch 1 and 2, sizes that are no multiple of 32 (odd ones too), where a padding path could differ,
# and an ordinary size, which runs the graph derived for ordinary sizes.
CASES = [(1, 63, 81), (2, 72, 104), (1, 7, 9), (1, 96, 128), (2, 96, 128)]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A DM-LRN B0 checkpoint that median-aligns, with its export cached once for the module.

    Its weights are channels-last, as the fast training path saves them (an export traced from
    them once fixed the batch of some resizes at 1).
    """
    torch.manual_seed(0)
    module = DepthCompletionSystem(model="dm_lrn_b0", align_median=True, channels_last=True).eval()
    path = tmp_path_factory.mktemp("run") / "run.ckpt"
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
                "pytorch-lightning_version": "2.6.0"}, path)
    return path, module


@pytest.fixture(scope="module")
def sessions(checkpoint):
    return {name: CompletionSession(checkpoint[0], name) for name in EXPORTED}


@pytest.mark.slow
@pytest.mark.parametrize("runtime", EXPORTED)
def test_exported_runtime_computes_pytorch_fp32_at_odd_sizes_and_batch_1(runtime, sessions, checkpoint, rgbd,
                                                                          caplog):
    session, module = sessions[runtime], checkpoint[1]
    assert session.runtime == runtime and session.align_median and session._ordinary is not None
    for n, height, width in CASES:
        rgb, depth = rgbd(n=n, h=height, w=width, seed=height, hole_fraction=0.4)
        expected = module.model.predict(rgb, depth, align_median=True).numpy()
        out = session(rgb.numpy(), depth.numpy())
        assert out.shape == (n, 1, height, width) and out.dtype == np.float32
        np.testing.assert_allclose(out, expected, rtol=1e-4, atol=1e-6)
    # The ordinary sizes ran the graph for them, which agreed with the general one at each shape.
    assert session._ordinary_checked == {(1, 96, 128): True, (2, 96, 128): True}
    assert not [record for record in caplog.records if record.name == "dmzoo.runtimes"]


@pytest.mark.slow
def test_the_export_is_cached_beside_the_checkpoint_by_hash_and_runtime_version(sessions, checkpoint, monkeypatch):
    path = checkpoint[0]
    cache = sorted(p.name for p in (path.parent / ".dmzoo-cache").iterdir())
    graph = next(name for name in cache if name.endswith(f"-aligned-graph{GRAPH_REVISION}-torch{torch.__version__}.onnx"))
    assert graph.startswith("run-") and len(graph.split("-")[1]) == 16
    assert graph.removesuffix(".onnx") + ".ordinary.onnx" in cache
    for runtime in EXPORTED:
        suffix = ".xml" if runtime == "openvino" else ".onnx"
        assert graph.removesuffix(".onnx") + f".{runtime}-{runtime_version(runtime)}{suffix}" in cache

    def no_export(*args, **kwargs):
        raise AssertionError("exported again")

    monkeypatch.setattr("dmzoo.export.export_onnx", no_export)
    for runtime in EXPORTED:
        assert CompletionSession(path, runtime).runtime == runtime  # read from the cache
    with pytest.raises(AssertionError, match="exported again"):  # another function: another graph
        CompletionSession(path, EXPORTED[0], align_median=False)


def test_a_new_graph_revision_exports_again_instead_of_reusing_the_cache(checkpoint, tmp_path, monkeypatch):
    exported = []

    def export(model, path):  # stands in for the 30 s export
        exported.append(path.name)
        path.write_bytes(b"graph")

    monkeypatch.setattr("dmzoo.export.export_onnx", export)
    path, module = checkpoint
    first = cached_onnx(module.model, True, path, tmp_path)
    assert cached_onnx(module.model, True, path, tmp_path) == first and len(exported) == 1  # reused
    monkeypatch.setattr("dmzoo.runtimes.GRAPH_REVISION", GRAPH_REVISION + 1)
    second = cached_onnx(module.model, True, path, tmp_path)
    assert exported == [first.name, second.name]
    assert second.name == first.name.replace(f"-graph{GRAPH_REVISION}-", f"-graph{GRAPH_REVISION + 1}-")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([first.name, second.name])


@pytest.mark.slow
@pytest.mark.skipif("onnxruntime" not in EXPORTED, reason="onnxruntime not installed")
def test_an_ordinary_graph_that_fails_a_check_leaves_no_file_and_says_so(sessions, tmp_path, monkeypatch, caplog):
    import onnx

    general = tmp_path / "model.onnx"
    shutil.copy(sessions["onnxruntime"].onnx_path, general)

    def invalid(model):
        raise onnx.checker.ValidationError("an invalid graph")

    def disk_full(model, path):
        with open(path, "wb") as handle:
            handle.write(b"half a gr")
        raise OSError(errno.ENOSPC, "No space left on device")

    for name, broken, error in (("onnx.checker.check_model", invalid, onnx.checker.ValidationError),
                                ("onnx.save", disk_full, OSError)):
        with monkeypatch.context() as patch:
            patch.setattr(name, broken)
            with pytest.raises(error):
                ordinary_graph(general)
        assert os.listdir(tmp_path) == ["model.onnx"]
    monkeypatch.setattr("dmzoo.runtimes._same_outputs", lambda got, expected: False)
    with caplog.at_level(logging.WARNING, logger="dmzoo.runtimes"):
        assert ordinary_graph(general) is None
    (record,) = [record for record in caplog.records if record.name == "dmzoo.runtimes"]
    assert record.getMessage().startswith(f"{general}: the graph derived for ordinary sizes differs from it at "
                                          "96x128 (largest relative difference ")
    assert record.getMessage().endswith("so it was not cached; every size runs the general graph")
    assert os.listdir(tmp_path) == ["model.onnx"]


@pytest.mark.slow
@pytest.mark.skipif(not EXPORTED, reason="no exported runtime installed")
def test_a_session_checks_the_ordinary_graph_at_each_shape_it_serves(sessions, checkpoint, rgbd, monkeypatch,
                                                                     caplog):
    session = CompletionSession(checkpoint[0], EXPORTED[0])  # from the cache
    ran = []
    for name in ("_engine", "_ordinary"):
        engine = getattr(session, name)
        monkeypatch.setattr(session, name, lambda rgb, depth, engine=engine, name=name: ran.append(name) or
                            engine(rgb, depth))
    monkeypatch.setattr("dmzoo.runtimes._same_outputs",  # as though it differed at 96x160
                        lambda got, expected: got.shape[-1] != 160 and _same_outputs(got, expected))
    ordinary, other = rgbd(n=1, h=96, w=128, seed=1), rgbd(n=1, h=96, w=160, seed=2)
    with caplog.at_level(logging.WARNING, logger="dmzoo.runtimes"):
        for rgb, depth in (ordinary, ordinary, other, other):
            session(rgb.numpy(), depth.numpy())
        general = session._engine(other[0].numpy(), other[1].numpy())
        np.testing.assert_allclose(session(other[0].numpy(), other[1].numpy()), general, rtol=1e-6)
    # Each shape's first batch ran both graphs; then 96x128 ran the ordinary graph, 96x160 the general one.
    assert ran == ["_ordinary", "_engine", "_ordinary", "_ordinary", "_engine", "_engine", "_engine", "_engine"]
    (record,) = [record for record in caplog.records if record.name == "dmzoo.runtimes"]
    assert record.getMessage().startswith(f"{session.onnx_path}: the graph for ordinary sizes differs from the general "
                                          f"graph at batch 1, 96x160 under {EXPORTED[0]} (largest relative difference ")
    assert record.getMessage().endswith("batches of that shape run the general graph")


# Completes two frames (an ordinary size and another) with each runtime named, in a fresh interpreter.
# The export itself (a minute apiece here) is replaced by a copy of the module's exported graph,
# written as export_onnx writes it and held open for a second, so that both processes are inside
# the write at once; the graph for ordinary sizes and each runtime's form of it are derived for real.
CONCURRENT_SESSION = """
import shutil, sys, time
import numpy as np
import torch
torch.set_num_threads(1)
import dmzoo.export
from dmzoo.atomic import atomic_paths
from dmzoo.runtimes import CompletionSession
checkpoint, runtimes, output, exported = sys.argv[1:]

def export_onnx(model, path):
    with atomic_paths(path) as (temporary,):
        shutil.copy(exported, temporary)
        time.sleep(1.0)

dmzoo.export.export_onnx = export_onnx
generator, outputs = np.random.default_rng(0), {}
for runtime in runtimes.split(","):
    session = CompletionSession(checkpoint, runtime)
    for height, width in ((96, 128), (63, 81)):
        rgb = generator.random((1, 3, height, width), np.float32)
        depth = ((0.5 + 4 * generator.random((1, 1, height, width))) * (generator.random((1, 1, height, width)) > 0.3))
        outputs[f"{runtime}-{height}x{width}"] = session(rgb, depth.astype(np.float32))
np.savez(output, **outputs)
"""


@pytest.mark.slow  # two processes deriving each runtime's graph at once
@pytest.mark.skipif(not EXPORTED, reason="no exported runtime installed")
def test_two_processes_exporting_one_checkpoint_at_once_both_succeed_and_share_one_cache(checkpoint, sessions,
                                                                                        tmp_path):
    path = tmp_path / "run.ckpt"
    shutil.copy(checkpoint[0], path)  # a fresh checkpoint file: nothing cached beside it
    exported = cached_onnx(checkpoint[1].model, True, checkpoint[0])  # the module's export, made by `sessions`
    runs = [subprocess.Popen([sys.executable, "-c", CONCURRENT_SESSION, str(path), ",".join(EXPORTED),
                              str(tmp_path / f"out{index}.npz"), str(exported)], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True) for index in range(2)]
    logs = [run.communicate(timeout=1200)[0] for run in runs]
    assert [run.returncode for run in runs] == [0, 0], [log[-2000:] for log in logs]
    first, second = (np.load(tmp_path / f"out{index}.npz") for index in range(2))
    assert sorted(first) == sorted(second) == sorted(f"{runtime}-{size}" for runtime in EXPORTED
                                                      for size in ("96x128", "63x81"))
    for key in first:
        np.testing.assert_allclose(first[key], second[key], rtol=1e-6)
    graph = f"run-{file_sha256(path)[:16]}-aligned-graph{GRAPH_REVISION}-torch{torch.__version__}"
    expected = {f"{graph}.onnx", f"{graph}.ordinary.onnx"}
    for runtime in EXPORTED:
        suffixes = (".xml", ".bin") if runtime == "openvino" else (".onnx",)
        expected |= {f"{stem}.{runtime}-{runtime_version(runtime)}{suffix}" for stem in (graph, f"{graph}.ordinary")
                     for suffix in suffixes}
    assert sorted(os.listdir(tmp_path / ".dmzoo-cache")) == sorted(expected)  # no temporaries


# Two OpenVINO sessions freed first-made-first, then a signal with a Python handler (SIGCHLD, as a
# DataLoader sets it) on the thread that compiled them. Run in a fresh interpreter: it is a crash.
FREED_OUT_OF_ORDER = """
import gc, signal, subprocess, sys
from dmzoo.runtimes import CompletionSession
first = CompletionSession(sys.argv[1], "openvino")
second = CompletionSession(sys.argv[1], "openvino")
del first
gc.collect()
del second
gc.collect()
signal.signal(signal.SIGCHLD, lambda *args: None)
subprocess.run([sys.executable, "-c", "pass"], check=True)
print("signal handled")
"""


@pytest.mark.slow
@pytest.mark.skipif("openvino" not in EXPORTED, reason="openvino not installed")
def test_openvino_sessions_freed_in_any_order_leave_signals_working(sessions, checkpoint):
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-c", FREED_OUT_OF_ORDER, str(checkpoint[0])], capture_output=True,
                            text=True, timeout=300, check=False)
    assert result.returncode == 0 and "signal handled" in result.stdout, (result.returncode, result.stderr[-2000:])


# Counts the usage events that OpenVINO's telemetry would send (none leaves the machine).
TELEMETRY_EVENTS = """
import os
import openvino_telemetry.utils.sender as sender
sent = []
sender.TelemetrySender.send = lambda self, backend, message: sent.append(message)
from dmzoo.runtimes import _openvino_core
_openvino_core()
print("events", len(sent), "optout", os.environ["OPENVINO_TELEMETRY_OPTOUT"])
"""


@pytest.mark.skipif("openvino" not in EXPORTED, reason="openvino not installed")
@pytest.mark.parametrize("user_choice", [None, "0"])
def test_openvino_telemetry_is_off_unless_the_user_chose(user_choice, monkeypatch):
    import subprocess
    import sys

    for variable in ("OPENVINO_TELEMETRY_OPTOUT", "CI", "TF_BUILD", "JENKINS_URL"):  # OpenVINO is quiet in CI
        monkeypatch.delenv(variable, raising=False)
    if user_choice is not None:
        monkeypatch.setenv("OPENVINO_TELEMETRY_OPTOUT", user_choice)
    result = subprocess.run([sys.executable, "-c", TELEMETRY_EVENTS], capture_output=True, text=True, timeout=120,
                            check=False)
    assert result.returncode == 0, result.stderr[-2000:]
    if user_choice is None:
        assert "events 0 optout 1" in result.stdout
    else:
        assert f"optout {user_choice}" in result.stdout


@pytest.mark.slow
@pytest.mark.skipif(not EXPORTED, reason="no exported runtime installed")
def test_complete_and_predict_with_an_exported_runtime_match_pytorch(sessions, checkpoint, tmp_path, capsys):
    from PIL import Image

    path, module = checkpoint
    generator = np.random.default_rng(0)
    rgb = generator.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    depth = np.where(generator.random((37, 53)) < 0.3, 0, generator.uniform(0.5, 4.5, (37, 53))).astype(np.float32)
    expected = complete(rgb, depth, module, runtime="torch")
    np.testing.assert_allclose(complete(rgb, depth, path, runtime=EXPORTED[0]), expected, rtol=1e-4)
    np.testing.assert_allclose(sessions[EXPORTED[0]].complete(rgb, depth), expected, rtol=1e-4)
    frames = tmp_path / "frames"
    (frames / "rgb").mkdir(parents=True)
    (frames / "depth").mkdir()
    Image.fromarray(rgb).save(frames / "rgb" / "a.png")
    Image.fromarray(np.rint(depth * 1000).astype(np.uint16)).save(frames / "depth" / "a.png")
    assert main(["complete", "--checkpoint", str(path), "--input", str(frames), "--output", str(tmp_path / "out"),
                 "--runtime", EXPORTED[0]]) == 0
    written = np.asarray(Image.open(tmp_path / "out" / "a_depth.png")) / 1000
    sensor = np.rint(depth * 1000) / 1000
    np.testing.assert_allclose(written, complete(rgb, sensor, module, runtime="torch"), atol=6e-4)
    assert "wrote 1 frame(s)" in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.skipif("onnxruntime" not in EXPORTED, reason="onnxruntime not installed")
def test_int8_quantisation_calibrates_on_the_frames_given(sessions, checkpoint, tmp_path, rgbd):
    import onnx
    from PIL import Image

    frames = tmp_path / "calibration"
    (frames / "rgb").mkdir(parents=True)
    (frames / "depth").mkdir()
    for index in range(2):
        rgb, depth = rgbd(n=1, h=48, w=64, seed=index)
        Image.fromarray((rgb[0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)).save(
            frames / "rgb" / f"{index}.png")
        Image.fromarray(np.rint(depth[0, 0].numpy() * 1000).astype(np.uint16)).save(frames / "depth" / f"{index}.png")
    fp32 = sessions["onnxruntime"].onnx_path
    int8 = quantize_int8(fp32, tmp_path / "int8.onnx", frames)
    ops = {node.op_type for node in onnx.load(str(int8)).graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    rgb, depth = rgbd(n=1, h=48, w=64, seed=0)
    exact = sessions["onnxruntime"](rgb.numpy(), depth.numpy())
    quantized = CompletionSession(int8, "onnxruntime", specialise=False)(rgb.numpy(), depth.numpy())
    relative = np.abs(quantized - exact) / exact
    assert 0 < np.median(relative) < 0.05  # another function, close to the fp32 one
    (tmp_path / "colour_only" / "rgb").mkdir(parents=True)
    with pytest.raises(ValueError, match=re.escape(f"{tmp_path / 'colour_only' / 'depth'}: depth folder does not "
                                                   "exist; put the depth maps in <root>/depth/")):
        quantize_int8(fp32, tmp_path / "bad.onnx", tmp_path / "colour_only")
    (tmp_path / "colour_only" / "depth").mkdir()
    with pytest.raises(ValueError, match=re.escape(f"{tmp_path / 'colour_only'}: no calibration frames (no stem has "
                                                   "both rgb/<stem>.jpg|png and depth/<stem>.png|tif|npy)")):
        quantize_int8(fp32, tmp_path / "bad.onnx", tmp_path / "colour_only")


def test_int8_calibration_frames_are_the_folder_layouts_first_frames_as_network_inputs(tmp_path):
    from fixtures import datasets
    from PIL import Image

    files = datasets.write_rgbd_folder(tmp_path, 3)
    frames = list(_calibration_frames(tmp_path, 1000.0, 2))
    assert len(frames) == 2
    for frame, stem in zip(frames, ["frame_0000", "frame_0001"]):
        rgb = np.asarray(Image.open(files[stem]["rgb"]).convert("RGB"))
        np.testing.assert_array_equal(frame["rgb"], (rgb.transpose(2, 0, 1)[None] / np.float32(255)))
        depth = np.asarray(Image.open(files[stem]["depth"])).astype(np.float32) / np.float32(1000)
        np.testing.assert_array_equal(frame["depth"], depth[None, None])


def test_auto_runs_the_fastest_installed_runtime_for_a_checkpoint_on_the_cpu(monkeypatch):
    monkeypatch.delenv("DMZOO_RUNTIME", raising=False)
    fastest = next(name for name in AUTO_ORDER if name in installed_runtimes())
    assert resolve_runtime("auto") == resolve_runtime() == fastest
    assert resolve_runtime("auto", from_file=False) == "torch"  # an in-memory network: nothing to cache beside
    assert resolve_runtime("auto", exportable=False) == "torch"
    assert resolve_runtime("auto", device="cuda:0") == "torch"
    monkeypatch.setattr("dmzoo.runtimes.installed_runtimes", lambda: ("torch",))
    assert resolve_runtime("auto") == "torch"
    monkeypatch.setenv("DMZOO_RUNTIME", "torch")
    assert resolve_runtime() == "torch"


def test_runtime_names_and_missing_runtimes_are_refused_with_the_fix(monkeypatch, tmp_path):
    with pytest.raises(ValueError, match=r"unknown runtime 'tensorrt'; choose auto, torch, onnxruntime, openvino"):
        resolve_runtime("tensorrt")
    monkeypatch.setenv("DMZOO_RUNTIME", "onnx")
    with pytest.raises(ValueError, match=r"unknown runtime 'onnx' \(from \$DMZOO_RUNTIME\)"):
        resolve_runtime()
    monkeypatch.setattr("dmzoo.runtimes.installed_runtimes", lambda: ("torch",))
    with pytest.raises(ValueError, match=r"pip install 'dmzoo\[onnx,openvino\]'"):
        resolve_runtime("openvino")
    with pytest.raises(ValueError, match="this network does not export"):
        resolve_runtime("onnxruntime", exportable=False)
    with pytest.raises(ValueError, match="runs on the CPU"):
        resolve_runtime("onnxruntime", device="cuda")
    graph = tmp_path / "model.onnx"
    graph.write_bytes(b"graph")  # refused before it is read
    with pytest.raises(ValueError, match=f"^{graph} is an ONNX graph: run it with runtime="):
        CompletionSession(graph, "torch")


def test_torch_session_leaves_the_callers_network_as_it_was(rgbd):
    torch.manual_seed(0)
    network = dmzoo.create_model("lrn_b0").train()
    session = CompletionSession(network)  # auto: PyTorch for an in-memory network
    rgb, depth = rgbd(n=1, h=32, w=48)
    with torch.no_grad():
        expected = network.eval()(rgb, depth).exp().numpy()
    network.train()
    np.testing.assert_allclose(session(rgb, depth), expected, rtol=1e-6)
    assert session.runtime == "torch" and network.training
