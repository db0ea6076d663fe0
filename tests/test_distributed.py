"""The global batch, batch norm over processes and the losses' global means, on one process.

The equality of several processes with one is in test_ddp_training.py (slow: it starts processes).
"""
from types import SimpleNamespace

import pytest
import torch
import torch.distributed as dist
from torch import nn

from dmzoo import DepthCompletionSystem
from dmzoo.callbacks import batch_norm_layers
from dmzoo.distributed import (BatchSplitError, GlobalBatch, SyncBatchNorm, count_devices, global_batch_norm,
                               split_global_batch, with_sync_batchnorm)
from dmzoo.losses.base import batch_mean, global_batch_mean, masked_mse
from dmzoo.models import create_model


@pytest.mark.parametrize("args, expected", [
    ((32, 1), (32, 1)), ((32, 4), (8, 1)), ((32, 2, 2), (8, 1)), ((32, 1, 1, 8), (8, 4)),
    ((32, 2, 1, 5), (4, 4)), ((16, 8, 1, 2), (2, 1)), ((16, 1, 1, 2), (2, 8)), ((7, 7), (1, 1)),
])
def test_the_global_batch_splits_over_devices_nodes_and_accumulation(args, expected):
    assert split_global_batch(*args) == expected


def test_a_split_that_does_not_divide_names_the_numbers():
    with pytest.raises(BatchSplitError) as error:
        split_global_batch(32, 3)
    assert str(error.value) == (
        "the global batch 32 (data.init_args.batch_size x trainer.accumulate_grad_batches) does not split over "
        "3 devices x 1 node = 3 processes: run 1, 2, 4, 8, 16, 32 processes (trainer.devices x trainer.num_nodes), "
        "or change the batch")
    with pytest.raises(BatchSplitError, match="over 2 devices x 2 nodes = 4 processes: run 1, 2, 3, 6 processes"):
        split_global_batch(6, 2, 2)
    with pytest.raises(BatchSplitError, match="max_per_device must be an int >= 1, got 0"):
        split_global_batch(32, 1, 1, 0)


@pytest.mark.parametrize("devices, expected", [(4, 4), ("4", 4), ([0, 1], 2), ("0,1,2", 3), ("1,", 1),
                                               ("auto", None), (None, None), (-1, None)])
def test_count_devices_reads_lightnings_devices(devices, expected):
    assert count_devices(devices) == expected


def fake_trainer(batch_size: int, devices: int, nodes: int = 1, accumulate: int = 1) -> SimpleNamespace:
    return SimpleNamespace(datamodule=SimpleNamespace(batch_size=batch_size), accumulate_grad_batches=accumulate,
                           num_devices=devices, num_nodes=nodes)


def test_global_batch_sets_the_split_for_fit_and_puts_the_config_back():
    trainer = fake_trainer(32, devices=4)
    callback = GlobalBatch()
    callback.setup(trainer, None, "fit")
    assert (trainer.datamodule.batch_size, trainer.accumulate_grad_batches) == (8, 1)
    callback.teardown(trainer, None, "fit")
    assert (trainer.datamodule.batch_size, trainer.accumulate_grad_batches) == (32, 1)
    limited = fake_trainer(32, devices=1)
    GlobalBatch(max_per_device=8).setup(limited, None, "fit")
    assert (limited.datamodule.batch_size, limited.accumulate_grad_batches) == (8, 4)
    promptda = fake_trainer(2, devices=4, accumulate=8)  # the global 16, 2 frames per device at most
    GlobalBatch().setup(promptda, None, "fit")
    assert (promptda.datamodule.batch_size, promptda.accumulate_grad_batches) == (2, 2)
    one = fake_trainer(32, devices=1)
    GlobalBatch().setup(one, None, "fit")
    assert (one.datamodule.batch_size, one.accumulate_grad_batches) == (32, 1)
    testing = fake_trainer(32, devices=4)
    GlobalBatch().setup(testing, None, "test")
    assert testing.datamodule.batch_size == 32
    with pytest.raises(BatchSplitError, match="global batch 32 .* over 3 devices x 1 node"):
        GlobalBatch().setup(fake_trainer(32, devices=3), None, "fit")
    with pytest.raises(ValueError, match="GlobalBatch needs Trainer.fit\\(model, datamodule\\) with a DataModule"):
        GlobalBatch().setup(SimpleNamespace(datamodule=None), None, "fit")
    with pytest.raises(ValueError, match="max_per_device must be an int >= 1 or None, got 0"):
        GlobalBatch(max_per_device=0)


def test_sync_batchnorm_keeps_each_layer_and_reverts_to_it(rgbd):
    torch.manual_seed(0)
    model = create_model("dm_lrn_b0").train()
    plain = {name: type(m) for name, m in model.named_modules()}
    rgb, depth = rgbd(n=2, h=32, w=32)
    torch.manual_seed(1)  # the same drop-connect draws in both forwards
    before = model(rgb, depth)
    keys = list(model.state_dict())
    SyncBatchNorm().apply(model)
    synced = {name: type(m) for name, m in model.named_modules() if type(m) is not plain[name]}
    assert set(synced) == {name for name, m in model.named_modules() if m in batch_norm_layers(model)}
    assert {cls.__name__ for cls in synced.values()} == {"SyncedBatchNorm2d", "SyncedBatchNormAct2d"}
    assert all(isinstance(m, plain[name]) for name, m in model.named_modules())  # timm's activation kept
    # One process: the layers compute what they computed (with the activation of BatchNormAct2d).
    torch.manual_seed(1)
    torch.testing.assert_close(model(rgb, depth), before, rtol=0, atol=0)
    assert list(model.state_dict()) == keys
    SyncBatchNorm().revert(model)
    assert {name: type(m) for name, m in model.named_modules()} == plain

    class OwnNorm(nn.BatchNorm2d):
        def forward(self, x):
            return x

    with pytest.raises(ValueError, match="cannot synchronise .*OwnNorm: its forward is its own"):
        SyncBatchNorm().apply(nn.Sequential(OwnNorm(3)))


@pytest.fixture
def one_process_group(tmp_path):
    """A process group of one (gloo): the collectives run, over one process."""
    dist.init_process_group("gloo", init_method=f"file://{tmp_path / 'group'}", rank=0, world_size=1)
    yield
    dist.destroy_process_group()


@pytest.mark.parametrize("momentum", [0.1, None])
def test_global_batch_norm_is_batch_norm_over_the_whole_batch(one_process_group, momentum):
    torch.manual_seed(0)
    x = (3.0 + 2.0 * torch.randn(4, 5, 6, 7)).requires_grad_()
    weight = torch.randn(4, 5, 6, 7)
    ours, reference = nn.BatchNorm2d(5, momentum=momentum), nn.BatchNorm2d(5, momentum=momentum)
    with torch.no_grad():
        ours.weight.uniform_(0.5, 2.0), ours.bias.uniform_(-1.0, 1.0)
    reference.load_state_dict(ours.state_dict())
    outputs, grads = [], []
    for layer, forward in ((ours, lambda v: global_batch_norm(ours, v)), (reference, reference)):
        for _ in range(2):  # the second step updates running statistics that are no longer the initial ones
            x.grad = None
            y = forward(x)
            (y * weight).sum().backward()
        outputs.append(y.detach()), grads.append((x.grad.clone(), layer.weight.grad.clone(), layer.bias.grad.clone()))
    torch.testing.assert_close(outputs[0], outputs[1], rtol=0, atol=2e-6)  # float32 sums in another order
    for ours_grad, reference_grad in zip(*grads):
        torch.testing.assert_close(ours_grad, reference_grad, rtol=1e-6, atol=1e-5)
    for name in ("running_mean", "running_var", "num_batches_tracked"):
        torch.testing.assert_close(getattr(ours, name), getattr(reference, name), rtol=0, atol=1e-6)
    half = global_batch_norm(ours, x.detach().bfloat16())
    assert half.dtype == torch.bfloat16


def test_batch_means_are_the_processes_means_only_inside_the_context(one_process_group):
    pred, gt = torch.rand(2, 1, 4, 4), torch.rand(2, 1, 4, 4)
    valid = torch.rand(2, 1, 4, 4) > 0.5
    expected = ((gt - pred).square() * valid).sum() / valid.sum()
    torch.testing.assert_close(masked_mse(pred, gt, valid), expected)
    with global_batch_mean():  # one process: the global batch is this one
        torch.testing.assert_close(masked_mse(pred, gt, valid), expected)
    assert batch_mean(torch.tensor(3.0), torch.tensor(0)) == 3.0  # no valid pixel: the sum, 0 in a loss


def test_dmzoo_fit_passes_dmzoos_sync_batchnorm_as_a_trainer_plugin(tmp_path):
    from dmzoo.reproduce import run

    for sync in (True, False):
        cli = run("sample", {"trainer.devices": 2, "trainer.strategy": "ddp", "trainer.sync_batchnorm": sync,
                             "trainer.default_root_dir": str(tmp_path)}, fit=False)
        layer_sync = cli.trainer.strategy._layer_sync  # where Lightning keeps the plugin it applies
        assert isinstance(layer_sync, SyncBatchNorm) if sync else layer_sync is None


def test_with_sync_batchnorm_adds_dmzoos_plugin_unless_one_is_named():
    from lightning.pytorch.plugins import TorchSyncBatchNorm

    from dmzoo.plugins import SafeCheckpointIO

    io, own = SafeCheckpointIO(), TorchSyncBatchNorm()
    io_and_sync = with_sync_batchnorm(io, True)
    assert len(io_and_sync) == 2 and io_and_sync[0] is io and isinstance(io_and_sync[1], SyncBatchNorm)
    assert with_sync_batchnorm([io], False) == [io] and with_sync_batchnorm(None, None) == []
    assert with_sync_batchnorm([own], True) == [own]


def test_the_system_refuses_lightnings_own_batch_norm_swap():
    from lightning.pytorch.plugins import TorchSyncBatchNorm

    system = DepthCompletionSystem(model="lrn_b0")
    system.on_fit_start()  # plain batch norm
    SyncBatchNorm().apply(system)
    system.on_fit_start()  # dmzoo's keeps each layer's class
    TorchSyncBatchNorm().apply(SyncBatchNorm().revert(system))  # Trainer(sync_batchnorm=True) without the plugin
    with pytest.raises(ValueError, match=r"^batch norm was swapped for torch.nn.SyncBatchNorm \(layer 'model\.\S+'\), "
                                         r"which runs on GPUs only and drops the activation of timm's BatchNormAct2d; "
                                         r"pass Trainer\(sync_batchnorm=True, "
                                         r"plugins=\[dmzoo.distributed.SyncBatchNorm\(\)\]\) instead$"):
        system.on_fit_start()


def test_dmzoo_fit_splits_the_configs_batch_with_its_global_batch_group():
    from dmzoo.reproduce import run

    cli = run("sample", {"global_batch.max_per_device": 1, "trainer.devices": 1}, fit=False)
    (callback,) = [c for c in cli.trainer.callbacks if isinstance(c, GlobalBatch)]
    assert callback.max_per_device == 1 and cli.datamodule.batch_size == 2
    assert cli.config.trainer.sync_batchnorm is True and cli.config.trainer.num_nodes == 1
