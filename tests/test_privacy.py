"""Nothing sent home: dmzoo's runtimes and PromptDA leave no telemetry under a fresh HOME and look up no host."""
import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dmzoo
from dmzoo.privacy import OPT_OUTS
from dmzoo.runtimes import installed_runtimes

SRC = str(Path(dmzoo.__file__).parents[1])
# Where the vendors keep device IDs and queued events: ONNX Runtime's 1DS folder, OpenVINO's
# ~/intel, and any file named like a telemetry store or an ID.
TELEMETRY_FILE = re.compile(r"(^|/)\.cache/Microsoft/|(^|/)intel/|telemetry|device_?id|analytics|(^|[_/])cid$", re.I)

# `dmzoo predict` of a graph under `auto` (ONNX Runtime) and under OpenVINO, then PromptDA built
# and run once (transformers, huggingface_hub, timm). Every host lookup is refused and recorded;
# OpenVINO's usage events are counted instead of sent.
SESSION = """
import json, socket, sys
lookups = []
def refused(host, *args, **kwargs):
    lookups.append(str(host))
    raise OSError(f"the privacy test refuses to look up {host}")
socket.getaddrinfo = refused
sent = None  # None: OpenVINO's sender is not installed, so no event could be counted
try:
    import openvino_telemetry.utils.sender as sender
    sent = []
    sender.TelemetrySender.send = lambda self, backend, message: sent.append(message)
except ImportError:
    pass
import torch
import dmzoo
from dmzoo.cli import main
graph, frames, out, runtimes, config = sys.argv[1:]
for runtime in runtimes.split(","):
    assert main(["complete", "--checkpoint", graph, "--input", frames, "--output", f"{out}/{runtime}",
                 "--runtime", runtime]) == 0
hub_telemetry_off = None
if config:
    net = dmzoo.create_model("prompt_da_vits", config=json.loads(config)).eval()
    with torch.no_grad():
        assert torch.isfinite(net(torch.rand(1, 3, 28, 28), 0.5 + torch.rand(1, 1, 28, 28))).all()
    import huggingface_hub.constants
    hub_telemetry_off = huggingface_hub.constants.HF_HUB_DISABLE_TELEMETRY
print("RESULT", json.dumps({"lookups": lookups, "openvino_events": None if sent is None else len(sent), "hub_telemetry_off": hub_telemetry_off}))
"""


def _tiny_graph(path: Path) -> Path:
    """An ONNX graph with dmzoo's inputs and output (depth plus a trace of RGB): a session opens in a blink."""
    import onnx
    from onnx import TensorProto, helper

    nodes = [helper.make_node("ReduceMean", ["rgb"], ["grey"], axes=[1], keepdims=1),
             helper.make_node("Mul", ["grey", "scale"], ["trace"]),
             helper.make_node("Add", ["depth", "trace"], ["completed"])]
    graph = helper.make_graph(
        nodes, "tiny", [helper.make_tensor_value_info("rgb", TensorProto.FLOAT, ["n", 3, "h", "w"]),
                        helper.make_tensor_value_info("depth", TensorProto.FLOAT, ["n", 1, "h", "w"])],
        [helper.make_tensor_value_info("completed", TensorProto.FLOAT, ["n", 1, "h", "w"])],
        [helper.make_tensor("scale", TensorProto.FLOAT, [], [1e-3])])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), path)
    return path


def _frames(root: Path) -> Path:
    """One 37 x 53 frame pair in the folder layout of ``dmzoo predict --input``."""
    from PIL import Image

    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    generator = np.random.default_rng(0)
    Image.fromarray(generator.integers(0, 256, (37, 53, 3), dtype=np.uint8)).save(root / "rgb" / "a.png")
    depth = np.where(generator.random((37, 53)) < 0.3, 0, generator.integers(500, 4500, (37, 53)))
    Image.fromarray(depth.astype(np.uint16)).save(root / "depth" / "a.png")
    return root


def _fresh_environment(home: Path) -> dict:
    """A new user's environment: HOME empty, no XDG folders, no CI (vendors stay quiet in CI), no opt-outs."""
    return {"HOME": str(home), "PATH": os.environ["PATH"], "LANG": "C.UTF-8", "PYTHONPATH": SRC,
            "OMP_NUM_THREADS": "1"}


@pytest.mark.slow
def test_runtimes_and_promptda_leave_no_telemetry_under_a_fresh_home(tmp_path):
    runtimes = [name for name in ("onnxruntime", "openvino") if name in installed_runtimes()]
    promptda = importlib.util.find_spec("transformers") is not None
    assert runtimes and promptda, "make install installs the onnx, openvino and promptda extras"
    config = ""
    if promptda:
        from test_prompt_da import TINY

        config = json.dumps(TINY)
    home = tmp_path / "home"
    home.mkdir()
    work = tmp_path / "work"
    work.mkdir()
    graph = _tiny_graph(work / "graph.onnx")
    # `auto` for ONNX Runtime, as `dmzoo predict` runs a graph when the user names no runtime.
    names = ["auto" if name == "onnxruntime" else name for name in runtimes]
    result = subprocess.run([sys.executable, "-c", SESSION, str(graph), str(_frames(work / "frames")),
                             str(work / "out"), ",".join(names), config],
                            env=_fresh_environment(home), capture_output=True, text=True, timeout=600, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout.split("RESULT ", 1)[1])
    created = sorted(str(path.relative_to(home)) for path in home.rglob("*") if path.is_file())
    telemetry = [name for name in created if TELEMETRY_FILE.search(name)]
    assert not telemetry, f"telemetry files under the fresh HOME: {telemetry}; every file created there: {created}"
    assert report["lookups"] == [], f"hosts looked up (an update check or upload): {report['lookups']}"
    if "openvino" in runtimes:  # counted by the patched sender: without dmzoo's opt-out, 1
        assert report["openvino_events"] == 0
    if promptda:
        assert report["hub_telemetry_off"] is True  # read by huggingface_hub at its import: dmzoo set it before
    for name in names:
        assert (work / "out" / name / "a_depth.png").is_file()


def test_import_dmzoo_sets_each_opt_out_and_keeps_the_users_choice(tmp_path):
    environment = {**_fresh_environment(tmp_path), "ORT_DISABLE_TELEMETRY": "0", "NO_ALBUMENTATIONS_UPDATE": ""}
    script = "import json, os, dmzoo; print(json.dumps({k: os.environ[k] for k in dmzoo.privacy.OPT_OUTS}))"
    result = subprocess.run([sys.executable, "-c", script], env=environment, capture_output=True, text=True,
                            timeout=120, check=True)
    assert json.loads(result.stdout) == {**OPT_OUTS, "ORT_DISABLE_TELEMETRY": "0", "NO_ALBUMENTATIONS_UPDATE": ""}
