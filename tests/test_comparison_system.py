"""The machinery every comparison model shares: padding and cropping, the clamp, official losses in training.

A two-output toy network stands in for the ported models, so that each rule is checked on a
function small enough to compute by hand.
"""
import lightning as L
import pytest
import torch
from torch import nn

from dmzoo.data.sample import MotorcycleDataModule
from dmzoo.losses import OutputsLoss, build_loss
from dmzoo.models import registry
from dmzoo.models.comparison import ComparisonNet, straight_through_clamp
from dmzoo.module import DepthCompletionSystem


class Toy(ComparisonNet):
    """``out = depth + 0.1 * mean(rgb) + scale * guide``, ``aux = 2 * depth``, on multiples of 4."""

    multiple = 4
    main_output = "out"
    extra_inputs = ("guide",)
    seen_sizes: list = []

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.scale = nn.Parameter(torch.tensor(1.0))

    def official(self, rgb, depth, mask, guide=None):
        Toy.seen_sizes.append(tuple(rgb.shape[-2:]))
        guide = torch.zeros_like(depth) if guide is None else guide
        return {"out": depth + 0.1 * rgb.mean(1, keepdim=True) + self.scale * guide, "aux": 2 * depth}


class ToyLoss(OutputsLoss):
    """Mean of ``|aux - gt|`` plus ``weight * |out - gt|``, over valid pixels; records its epochs."""

    def __init__(self):
        super().__init__()
        self.epochs, self.extra = [], nn.Linear(1, 1)  # a parameter of the loss's own

    def set_epoch(self, epoch):
        self.epochs.append(epoch)

    def forward(self, outputs, gt, mask=None):
        valid = gt > 0
        return ((outputs["aux"] - gt).abs()[valid].mean() + (outputs["out"] - gt).abs()[valid].mean()
                + 0 * self.extra.weight.sum())


@pytest.fixture
def toy_model():
    registry._MODELS["toy_comparison"] = lambda pretrained=False, **kw: Toy(**kw)
    yield "toy_comparison"
    del registry._MODELS["toy_comparison"]


def test_outputs_are_cropped_back_and_depth_is_padded_as_missing():
    Toy.seen_sizes.clear()
    model = Toy()
    rgb, depth = torch.rand(2, 3, 7, 10), torch.rand(2, 1, 7, 10) + 1
    guide = torch.rand(2, 1, 7, 10)
    out = model.outputs(rgb, depth, guide=guide)
    assert Toy.seen_sizes == [(8, 12)]
    assert {k: tuple(v.shape) for k, v in out.items()} == {"out": (2, 1, 7, 10), "aux": (2, 1, 7, 10)}
    torch.testing.assert_close(out["out"], depth + 0.1 * rgb.mean(1, keepdim=True) + guide)
    torch.testing.assert_close(model(rgb, depth, guide=guide), out["out"].log())


def test_the_clamp_keeps_the_log_finite_and_passes_the_gradient():
    model = Toy(min_depth=0.01, max_depth=5.0)
    depth = torch.tensor([-3.0, 0.0, 1.0, 9.0]).view(1, 1, 1, 4).requires_grad_()
    log = model.log_depth({"out": depth})
    torch.testing.assert_close(log.exp().detach(), torch.tensor([0.01, 0.01, 1.0, 5.0]).view(1, 1, 1, 4))
    log.sum().backward()
    # d log(clamp(d)) / dd taken as 1 / clamp(d): a prediction below 0 m is still pushed up.
    torch.testing.assert_close(depth.grad, 1 / torch.tensor([0.01, 0.01, 1.0, 5.0]).view(1, 1, 1, 4))
    x = torch.tensor([-1.0, 2.0], requires_grad=True)
    straight_through_clamp(x, 0.5).sum().backward()
    assert x.grad.tolist() == [1.0, 1.0]
    with pytest.raises(ValueError, match="max_depth must exceed min_depth"):
        Toy(min_depth=1.0, max_depth=0.5)
    with pytest.raises(ValueError, match="min_depth must be > 0"):
        Toy(min_depth=0.0)


def test_keyword_inputs_are_checked():
    model, rgb, depth = Toy(), torch.rand(1, 3, 8, 8), torch.rand(1, 1, 8, 8)
    with pytest.raises(TypeError, match=r"unknown keyword inputs \['normals'\]; it takes: guide"):
        model(rgb, depth, normals=torch.zeros(1, 3, 8, 8))
    with pytest.raises(ValueError, match=r"guide must be N x C x H x W with the RGB's N, H and W \(1, 8, 8\)"):
        model(rgb, depth, guide=torch.zeros(1, 1, 4, 8))
    with pytest.raises(ValueError, match="guide must be finite floats"):
        model(rgb, depth, guide=torch.full((1, 1, 8, 8), float("nan")))


def test_an_official_loss_needs_the_official_outputs():
    loss = build_loss(ToyLoss(), reduction="pixels")  # keeps its own reduction
    assert loss.takes_outputs
    with pytest.raises(ValueError, match="trains on a comparison model's official outputs, but none were given"):
        loss(torch.zeros(1, 1, 2, 2), torch.ones(1, 1, 2, 2))
    outputs = {"out": torch.full((1, 1, 2, 2), 3.0), "aux": torch.full((1, 1, 2, 2), 2.0)}
    total, _ = loss(torch.zeros(1, 1, 2, 2), torch.ones(1, 1, 2, 2), outputs=outputs)
    assert float(total.detach()) == pytest.approx(1.0 + 2.0)


def test_training_uses_the_official_outputs_schedule_and_loss_parameters(toy_model, monkeypatch):
    monkeypatch.setattr("dmzoo.module.build_loss", lambda spec, reduction=None: build_loss(ToyLoss()))
    module = DepthCompletionSystem(model=toy_model, loss="l1", lr=1e-2, lr_schedule="step",
                                   lr_schedule_kwargs={"step_size": 1})
    configured = module.configure_optimizers()
    optimizer, scheduler = configured["optimizer"], configured["lr_scheduler"]["scheduler"]
    loss_parameters = {id(p) for p in module.loss.parameters()}
    assert loss_parameters <= {id(p) for group in optimizer.param_groups for p in group["params"]}
    assert type(scheduler).__name__ == "StepLR" and scheduler.gamma == 0.5 and scheduler.step_size == 1
    data = MotorcycleDataModule(crop_size=(16, 20), batch_size=2, samples_per_epoch=2, eval_views=1)
    trainer = L.Trainer(max_epochs=3, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, limit_val_batches=0)
    trainer.fit(module, data)
    assert module.loss.losses["ToyLoss"].epochs == [0, 1, 2]
    assert trainer.optimizers[0].param_groups[0]["lr"] == pytest.approx(1e-2 * 0.5 ** 3)


def test_the_batch_brings_keyword_inputs(toy_model):
    module = DepthCompletionSystem(model=toy_model, loss="l1")
    rgb, depth = torch.rand(1, 3, 8, 8), torch.rand(1, 1, 8, 8) + 1
    guide = torch.ones(1, 1, 8, 8)
    batch = {"rgb": rgb, "depth": depth, "gt": depth, "guide": guide, "other": guide}
    assert set(module.extra_inputs(batch)) == {"guide"}
    torch.testing.assert_close(module.infer(rgb, depth, guide=guide), module.model(rgb, depth, guide=guide))
    assert not torch.allclose(module.infer(rgb, depth), module.infer(rgb, depth, guide=guide))


def test_plateau_follows_validation_rmse(toy_model):
    module = DepthCompletionSystem(model=toy_model, lr_schedule="plateau", lr_schedule_kwargs={"patience": 2})
    scheduler = module.configure_optimizers()["lr_scheduler"]
    assert scheduler["monitor"] == "val/rmse" and scheduler["interval"] == "epoch"
    assert scheduler["scheduler"].patience == 2 and scheduler["scheduler"].factor == 0.5
    with pytest.raises(ValueError, match="unknown lr_schedule 'cosine'; choose one of"):
        DepthCompletionSystem(model=toy_model, lr_schedule="cosine")


def test_the_clamp_of_a_bf16_output_far_below_zero_stays_at_min_depth():
    # Under bf16 autocast a prediction of -300 m plus (1 mm + 300 m) rounds to 0 m: the clamp must
    # not be built that way, and the log is taken in float32.
    model = Toy(min_depth=1e-3)
    depth = torch.tensor([-300.0, 2.0], dtype=torch.bfloat16).view(1, 1, 1, 2).requires_grad_()
    log = model.log_depth({"out": depth})
    assert log.dtype == torch.float32 and torch.isfinite(log).all()
    torch.testing.assert_close(log.detach().exp(), torch.tensor([1e-3, 2.0]).view(1, 1, 1, 2))
    log.sum().backward()
    assert torch.isfinite(depth.grad.float()).all() and float(depth.grad[0, 0, 0, 0]) > 0
