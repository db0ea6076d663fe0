"""BatchNormSchedule: batch norm trains in epoch 1 only (authors' and paper's forms); the image panel layout."""
import lightning as L
import numpy as np
import pytest
import torch

from timm.layers import DropPath

from dmzoo import DepthCompletionSystem
from dmzoo.callbacks import BatchNormSchedule, batch_norm_layers, depth_panel
from dmzoo.colour import colourise


class Snapshots(L.Callback):
    """Copies of BN running statistics, BN affine weights and one conv weight after each epoch, and
    per epoch whether any batch-norm layer and any drop-connect layer was in training mode at a step."""

    def __init__(self):
        self.epochs = []
        self.modes = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if len(self.modes) <= trainer.current_epoch:
            self.modes.append({"bn": False, "drop_path": False})
        modes = self.modes[trainer.current_epoch]
        modes["bn"] |= any(m.training for m in batch_norm_layers(pl_module))
        modes["drop_path"] |= any(m.training for m in pl_module.modules() if isinstance(m, DropPath))

    def on_train_epoch_end(self, trainer, pl_module):
        bns = [m for m in batch_norm_layers(pl_module) if m.weight is not None]
        self.epochs.append({
            "mean": torch.cat([m.running_mean for m in bns]).clone(),
            "var": torch.cat([m.running_var for m in bns]).clone(),
            "affine": torch.cat([torch.cat([m.weight, m.bias]) for m in bns]).detach().clone(),
            "conv": pl_module.model.decoder.adapt[0].weight.detach().clone(),
        })


def fit(tmp_path, sample_datamodule, callbacks, epochs=3):
    L.seed_everything(0)
    module = DepthCompletionSystem(model="lrn_b0", lr=1e-2)
    initial = torch.cat([m.running_mean for m in batch_norm_layers(module) if m.weight is not None]).clone()
    data = sample_datamodule(emulator="uniform", emulator_kwargs={"num_points": 300})
    snapshots = Snapshots()
    L.Trainer(accelerator="cpu", max_epochs=epochs, logger=False, enable_checkpointing=False,
              enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0,
              callbacks=[*callbacks, snapshots], default_root_dir=tmp_path).fit(module, data)
    return initial, snapshots.epochs, snapshots.modes


def test_authors_mode_runs_the_network_in_eval_mode_after_epoch_one(tmp_path, sample_datamodule):
    initial, epochs, modes = fit(tmp_path, sample_datamodule, [BatchNormSchedule(finetune_epochs=1)], epochs=2)
    assert not torch.equal(epochs[0]["mean"], initial)  # statistics fine-tuned in epoch 1
    assert torch.equal(epochs[1]["mean"], epochs[0]["mean"]) and torch.equal(epochs[1]["var"], epochs[0]["var"])
    assert not torch.equal(epochs[1]["affine"], epochs[0]["affine"])  # affine weights keep training
    assert not torch.equal(epochs[1]["conv"], epochs[0]["conv"])
    assert modes == [{"bn": True, "drop_path": True}, {"bn": False, "drop_path": False}]


def test_paper_mode_fixes_batch_norm_and_keeps_drop_connect(tmp_path, sample_datamodule):
    initial, epochs, modes = fit(tmp_path, sample_datamodule, [BatchNormSchedule(finetune_epochs=1, mode="paper")])
    assert not torch.equal(epochs[0]["mean"], initial)  # statistics fine-tuned in epoch 1
    for later in epochs[1:]:
        for key in ("mean", "var", "affine"):
            assert torch.equal(later[key], epochs[0][key]), key
    assert not torch.equal(epochs[2]["conv"], epochs[1]["conv"])  # the rest keeps training
    assert modes[1:] == [{"bn": False, "drop_path": True}] * 2


def test_without_the_schedule_batch_norm_keeps_changing(tmp_path, sample_datamodule):
    _, epochs, _ = fit(tmp_path, sample_datamodule, [], epochs=2)
    for key in ("mean", "var", "affine"):
        assert not torch.equal(epochs[1][key], epochs[0][key]), key


def test_freeze_affine_false_freezes_only_the_statistics(tmp_path, sample_datamodule):
    _, epochs, _ = fit(tmp_path, sample_datamodule, [BatchNormSchedule(finetune_epochs=1, mode="paper", freeze_affine=False)],
                      epochs=2)
    assert torch.equal(epochs[1]["mean"], epochs[0]["mean"])
    assert not torch.equal(epochs[1]["affine"], epochs[0]["affine"])


def test_schedule_rejects_bad_arguments():
    with pytest.raises(ValueError, match="finetune_epochs must be an int >= 0"):
        BatchNormSchedule(finetune_epochs=-1)
    with pytest.raises(ValueError, match="mode must be 'authors'"):
        BatchNormSchedule(mode="frozen")
    with pytest.raises(ValueError, match="submodule 'model.nothing' not found"):
        BatchNormSchedule(submodule="model.nothing").layers(DepthCompletionSystem(model="lrn_b0"))
    encoder_only = BatchNormSchedule(submodule="model.encoder").layers(DepthCompletionSystem(model="dm_lrn_b0"))
    everything = BatchNormSchedule().layers(DepthCompletionSystem(model="dm_lrn_b0"))
    assert 0 < len(encoder_only) < len(everything)


def test_batch_norm_layers_are_torchs_batch_norms_and_their_subclasses():
    from timm.layers import BatchNormAct2d

    model = torch.nn.Sequential(torch.nn.BatchNorm1d(2), torch.nn.BatchNorm2d(2), torch.nn.BatchNorm3d(2),
                                torch.nn.SyncBatchNorm(2), BatchNormAct2d(2), torch.nn.LayerNorm(2),
                                torch.nn.GroupNorm(1, 2), torch.nn.InstanceNorm2d(2))
    assert [type(m).__name__ for m in batch_norm_layers(model)] == [
        "BatchNorm1d", "BatchNorm2d", "BatchNorm3d", "SyncBatchNorm", "BatchNormAct2d"]


def test_colourise_maps_the_range_onto_the_colour_map_and_nan_to_black():
    rgb = colourise(np.array([[0.0, 0.5, 1.0], [2.0, -1.0, np.nan]]), 0.0, 1.0, "gray")
    assert rgb.dtype == np.uint8 and rgb.shape == (2, 3, 3)
    grey = np.array([[0, 128, 255], [255, 0, 0]], np.uint8)
    np.testing.assert_array_equal(rgb, np.repeat(grey[..., None], 3, axis=2))


def test_depth_panel_tiles_rgb_sensor_prediction_gt_and_error():
    rgb = torch.zeros(3, 4, 6)
    rgb[0] = 1.0  # pure red
    gt = torch.full((1, 4, 6), 2.0)
    gt[0, 0, 0] = 0.0  # one pixel without ground truth
    sensor = torch.zeros(1, 4, 6)
    sensor[0, 1, 1] = 2.0
    pred = torch.full((1, 4, 6), 2.5)
    panel = depth_panel(rgb, sensor, pred, gt)
    assert panel.shape == (4, 30, 3) and panel.dtype == np.uint8
    assert (panel[:, :6] == [255, 0, 0]).all()
    assert (panel[0, 6 + 0] == 0).all() and panel[1, 6 + 1].any()  # missing sensor pixels black
    assert (panel[0, 18 + 0] == 0).all() and (panel[0, 24 + 0] == 0).all()  # no gt: black gt and error
    from matplotlib import colormaps
    # constant gt -> its range collapses to 2 m; the prediction (2.5 m) saturates at the top colour
    top = (np.asarray(colormaps["turbo"](1.0)[:3]) * 255 + 0.5).astype(np.uint8)
    assert (panel[2, 12 + 3] == top).all()
