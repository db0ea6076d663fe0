"""Two-process DDP on the CPU (gloo) gives the test metrics of a single process."""
import lightning as L
import pytest
import torch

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
