"""Two-process DDP on the CPU (gloo) gives the test metrics, and the training step, of a single process.

The step: two processes of 2 frames each (ddp_spawn), and two torchrun "nodes" of one process
on localhost, give the gradients, weights and batch-norm statistics of one process of the 4
frames (tests/ddp_step.py).
"""
import os
import socket
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch

from ddp_step import VALID_FRACTIONS, build_system, fit_one_step
from dmzoo import DepthCompletionSystem
from dmzoo.data.sample import MotorcycleDataModule

pytestmark = pytest.mark.slow  # two processes


def run_test(tmp_path, devices):
    torch.manual_seed(0)
    module = DepthCompletionSystem(model="lrn_b0")
    module.load_state_dict(torch.load(tmp_path / "weights.pt"))
    data = MotorcycleDataModule(eval_views=4, holdout_fraction=0.1, emulator="uniform",
                                emulator_kwargs={"num_points": 400})
    strategy = "ddp_spawn" if devices > 1 else "auto"
    trainer = L.Trainer(accelerator="cpu", devices=devices, strategy=strategy, logger=False,
                        enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path)
    (metrics,) = trainer.test(module, data, verbose=False)
    return metrics


def test_two_process_ddp_test_metrics_match_one_process(tmp_path):
    torch.manual_seed(0)
    torch.save(DepthCompletionSystem(model="lrn_b0").state_dict(), tmp_path / "weights.pt")
    single = run_test(tmp_path, devices=1)
    ddp = run_test(tmp_path, devices=2)
    assert set(ddp) == set(single) and "test/rmse" in single
    for key, value in single.items():
        assert ddp[key] == pytest.approx(value, rel=1e-5, abs=1e-7), key


# ------------------------------------------------------------------ the step of the global batch
@pytest.fixture(scope="module")
def single_steps(tmp_path_factory):
    """Model -> (its starting weights, the record of one process's step on the 4 frames)."""
    folder, steps = tmp_path_factory.mktemp("single"), {}
    for model in ("dm_lrn_b0", "van_gansbeke2019"):
        weights = folder / f"{model}.pt"
        torch.save(build_system(model).state_dict(), weights)
        fit_one_step(model, weights, folder / f"{model}_single.pt")
        steps[model] = weights, torch.load(folder / f"{model}_single.pt")
    return steps


def assert_same_step(record, single):
    """The gradients DDP hands the optimiser, the weights and running statistics after the step: within 1e-6."""
    assert single["batch"] == 4 and record["batch"] == 2  # GlobalBatch: 2 frames per process
    assert any(name.startswith("Synced") for name in record["classes"])  # dmzoo's SyncBatchNorm ran the step
    assert set(record["grads"]) == set(single["grads"]) and list(record["state"]) == list(single["state"])
    for kind in ("grads", "state"):
        for name, value in single[kind].items():
            torch.testing.assert_close(record[kind][name], value, rtol=0, atol=1e-6, msg=f"{kind} {name}")
    moved = max((single["state"][k] - 1).abs().max() for k in single["state"] if k.endswith("running_var"))
    assert moved > 0.1  # batch norm's statistics took the step


@pytest.mark.parametrize("model", ["dm_lrn_b0", "van_gansbeke2019"])
def test_two_processes_step_as_one_process_of_the_global_batch(single_steps, tmp_path, model):
    # The shards (frames 0, 2 and 1, 3) hold very different numbers of valid pixels: a mean of
    # each process's pixel mean would weigh them otherwise than the mean over the global batch.
    assert VALID_FRACTIONS[0] + VALID_FRACTIONS[2] > 2 * (VALID_FRACTIONS[1] + VALID_FRACTIONS[3])
    weights, single = single_steps[model]
    fit_one_step(model, weights, tmp_path / "ddp.pt", devices=2, strategy="ddp_spawn")
    assert_same_step(torch.load(tmp_path / "ddp.pt"), single)


def test_two_torchrun_nodes_of_one_process_step_as_one_process(single_steps, tmp_path):
    weights, single = single_steps["dm_lrn_b0"]
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    tests = Path(__file__).resolve().parent
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tests.parent / "src"), str(tests)])}
    nodes = [subprocess.Popen([sys.executable, "-m", "torch.distributed.run", "--nnodes", "2", "--node-rank", str(rank),
                               "--nproc-per-node", "1", "--master-addr", "127.0.0.1", "--master-port", str(port),
                               str(tests / "ddp_step.py"), "dm_lrn_b0", str(weights), str(tmp_path / "nodes.pt")],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for rank in (0, 1)]
    outputs = [node.communicate(timeout=240)[0] for node in nodes]
    assert [node.returncode for node in nodes] == [0, 0], outputs[0][-3000:] + outputs[1][-3000:]
    assert "GLOBAL_RANK: 1, MEMBER: 2/2" in outputs[1]
    assert_same_step(torch.load(tmp_path / "nodes.pt"), single)
