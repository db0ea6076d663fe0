"""Every file in benchmarks/ runs in its quick form and prints its result line; timings are never checked.

Each benchmark runs as ``python benchmarks/<file> --quick`` would, in a process of its own forked
from a server that has imported torch, Lightning and dmzoo once (multiprocessing's forkserver
with preloaded modules): a fresh interpreter per benchmark would spend most of this module's
time importing them again. The child runs the script as ``__main__`` with its folder first on
``sys.path``, one torch thread (two stall on a shared 2-core machine), a temporary working
directory and cache home, and its output in a file that the test reads.
"""
from __future__ import annotations

import multiprocessing
import os
import re
import runpy
import sys
from pathlib import Path

import pytest

from dmzoo.data.layouts import LAYOUTS

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
NUMBER = r"[\d.]+"
#: benchmark -> its result line (a regex matched against whole lines of its output).
RESULT_LINES = {
    "capture_reading.py": rf"scannet_sens +\d+x\d+ +{NUMBER} +{NUMBER} +{NUMBER} +{NUMBER} +{NUMBER}x",
    "comparison_models.py": rf"\| huang2019 \| {NUMBER} \| {NUMBER} \| \d+ \| {NUMBER} \| \d+ \| {NUMBER} \|",
    "dataloading.py": rf"NYUv2 raw per worker: cache_dir \+ segments {NUMBER} frames/s vs no caches {NUMBER} "
                      rf"\(\d+x, cache_dir alone {NUMBER}x\); 8 workers cannot feed the GPU: .*",
    "gpu.py": rf"dmzoo default vs the authors' step, CPU .*: dm_lrn_b0 train {NUMBER}x \(.*\), eval {NUMBER}x fp32 / "
              rf"{NUMBER}x bf16; dm_lrn_b4 train {NUMBER}x \(.*\), eval {NUMBER}x fp32 / {NUMBER}x bf16",
    "inference.py": rf"fastest exact inference vs fp32 eager: dm_lrn_b0 {NUMBER}x \(.*\)",
    "losses.py": rf"64x80 +dm_lrn_b0 step +\| +{NUMBER} +{NUMBER} \| +{NUMBER}x +100\.00%",
    "metrics.py": r"rel=False gives the same rmse: True",
    "modulation_cost.py": rf"dm_lrn_lite_b0 +{NUMBER} +{NUMBER} +{NUMBER} +{NUMBER}x",
    "precision_curves.py": rf"curve gap, fp32 seed 0 vs seed 1 \(noise\): {NUMBER}; bf16 vs fp32, same seed: "
                           rf"{NUMBER} \({NUMBER}x the noise\)",
    "profile_step.py": rf"sum +{NUMBER} +{NUMBER}",
    "sampling.py": rf"felzenszwalb +{NUMBER} +{NUMBER} +{NUMBER} +{NUMBER}x +{NUMBER}%",
    "scale_alignment.py": rf"log_l1 +{NUMBER} +{NUMBER} +{NUMBER}",
    "stream.py": rf"stream \(no-realtime: every frame completed\): 4 frame\(s\) delivered, 4 completed, 0 dropped, "
                 rf"0 failed; {NUMBER} frames/s .*",
    "train_step.py": rf"default training path \(channels-last(\+bf16)?\) vs fp32 eager: dm_lrn_b0 {NUMBER}x",
    "training_levers.py": rf"dmzoo's train step against bf16 depthwise layers and against separate resizes: "
                          rf"dm_lrn_b0 {NUMBER}x and {NUMBER}x",
}
#: The quick forms that cannot be made fast, and why.
SLOW = {"inference.py": "exports to ONNX Runtime and OpenVINO and quantises to int8 (about 2.5 min here)",
        "train_step.py": "times every row in a fresh process that imports Lightning (about 1.5 min here)"}
PRELOAD = ["numpy", "cv2", "torch", "lightning", "dmzoo.module", "dmzoo.data", "dmzoo.metrics", "dmzoo.losses"]
TIMEOUT_S = 600


def _run_script(path: str, log: str, cwd: str, env: dict[str, str]) -> None:
    """In the forked child: ``python path --quick``, its stdout and stderr into ``log``."""
    import torch

    os.environ.update(env)
    os.chdir(cwd)
    descriptor = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(descriptor, 1)
    os.dup2(descriptor, 2)
    torch.set_num_threads(1)
    sys.argv = [path, "--quick"]
    sys.path.insert(0, os.path.dirname(path))
    runpy.run_path(path, run_name="__main__")


@pytest.fixture(scope="module")
def forkserver():
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(PRELOAD)
    return context


def run_quick(forkserver, name: str, tmp_path: Path) -> str:
    """The output of ``benchmarks/<name> --quick``; fails with it unless it exits 0."""
    log = tmp_path / "output.txt"
    env = {"OMP_NUM_THREADS": "1", "XDG_CACHE_HOME": str(tmp_path / "cache"), "MPLBACKEND": "Agg"}
    process = forkserver.Process(target=_run_script, args=(str(BENCHMARKS / name), str(log), str(tmp_path), env))
    process.start()
    process.join(TIMEOUT_S)
    if process.is_alive():
        process.kill()
        process.join()
        pytest.fail(f"benchmarks/{name} --quick ran past {TIMEOUT_S} s:\n{log.read_text()[-3000:]}")
    output = log.read_text()
    assert process.exitcode == 0, f"benchmarks/{name} --quick exited with {process.exitcode}:\n{output[-3000:]}"
    return output


def test_every_benchmark_has_a_quick_form_and_a_result_line():
    assert sorted(path.name for path in BENCHMARKS.glob("*.py")) == sorted(RESULT_LINES)
    for name in RESULT_LINES:
        assert "--quick" in (BENCHMARKS / name).read_text(), f"benchmarks/{name} has no --quick form"


def assert_result_line(name: str, output: str) -> None:
    assert re.search(rf"^{RESULT_LINES[name]}$", output, re.MULTILINE), \
        f"benchmarks/{name} --quick printed no result line /{RESULT_LINES[name]}/:\n{output[-3000:]}"


@pytest.mark.parametrize("name", [pytest.param(name, marks=[pytest.mark.slow] if name in SLOW else [])
                                  for name in RESULT_LINES if name != "dataloading.py"])
def test_quick_form_prints_its_result_line(forkserver, name, tmp_path):
    assert_result_line(name, run_quick(forkserver, name, tmp_path))


def test_dataloading_reports_every_datamodule_and_every_layout(forkserver, tmp_path):
    output = run_quick(forkserver, "dataloading.py", tmp_path)
    assert_result_line("dataloading.py", output)
    rows = {line.split("  ")[0] for line in output.splitlines()}
    for row in ("Matterport3D, sensor + augment", "ScanNet, sensor", "NYUv2 labelled, felzenszwalb",
                "NYUv2 labelled, sparse 500 points", "NYUv2 sparse, Ma & Karaman h5", "NYUv2 raw, no caches",
                "NYUv2 raw, cache_dir", "NYUv2 raw, cache_dir + segments", "KITTI, sensor, crop + flip",
                "folder rgb/ depth/ gt/, sensor", "embedded sample, felzenszwalb"):
        assert row in rows, f"no row {row!r}:\n{output}"
    for layout in LAYOUTS:
        skipped = f"capture layout {layout!r}: skipped, no fixture writer"
        assert f"capture {layout}, felzenszwalb" in rows or any(line.startswith(skipped)
                                                                for line in output.splitlines()), layout
    assert re.search(r"^GPU rate: dm_lrn_b4 trains on 3 x [\d.]+ = [\d.]+ GFLOP per 256x320 frame .* assumed "
                     r"sustained bf16 989\.4 TFLOP/s x 3% utilisation", output, re.MULTILINE), output
