"""The runtimes of dmzoo.runtimes compute PyTorch's function; `auto`, the export cache, int8."""
import numpy as np
import pytest
import torch

import dmzoo
from dmzoo import DepthCompletionSystem
from dmzoo.cli import main
from dmzoo.inference import complete
from dmzoo.runtimes import (AUTO_ORDER, CompletionSession, installed_runtimes, quantize_int8, resolve_runtime,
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
def test_exported_runtime_computes_pytorch_fp32_at_odd_sizes_and_batch_1(runtime, sessions, checkpoint, rgbd):
    session, module = sessions[runtime], checkpoint[1]
    assert session.runtime == runtime and session.align_median and session._ordinary is not None
    for n, height, width in CASES:
        rgb, depth = rgbd(n=n, h=height, w=width, seed=height, hole_fraction=0.4)
        expected = module.model.predict(rgb, depth, align_median=True).numpy()
        out = session(rgb.numpy(), depth.numpy())
        assert out.shape == (n, 1, height, width) and out.dtype == np.float32
        np.testing.assert_allclose(out, expected, rtol=1e-4, atol=1e-6)


@pytest.mark.slow
def test_the_export_is_cached_beside_the_checkpoint_by_hash_and_runtime_version(sessions, checkpoint, monkeypatch):
    path = checkpoint[0]
    cache = sorted(p.name for p in (path.parent / ".dmzoo-cache").iterdir())
    graph = next(name for name in cache if name.endswith(f"-aligned-torch{torch.__version__}.onnx"))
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
    assert main(["predict", "--checkpoint", str(path), "--input", str(frames), "--output", str(tmp_path / "out"),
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
    with pytest.raises(ValueError, match="calibration depth folder does not exist; put sensor depth maps in depth/"):
        quantize_int8(fp32, tmp_path / "bad.onnx", tmp_path / "colour_only")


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


def test_runtime_names_and_missing_runtimes_are_refused_with_the_fix(monkeypatch):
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
    with pytest.raises(ValueError, match="an ONNX graph: run it with runtime="):
        CompletionSession("model.onnx", "torch")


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
