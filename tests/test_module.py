"""DepthCompletionSystem: training on the sample, metrics, checkpoint round trip."""
import lightning as L
import pytest
import torch

from dmzoo import DepthCompletionSystem
from dmzoo.module import fused_adam_supported


def trainer(tmp_path, **kwargs):
    kwargs.setdefault("max_epochs", 2)
    return L.Trainer(accelerator="cpu", devices=1, default_root_dir=tmp_path, logger=False,
                     enable_progress_bar=False, enable_model_summary=False,
                     num_sanity_val_steps=0, **kwargs)


@pytest.fixture
def datamodule(sample_datamodule):
    return sample_datamodule(crop_size=(64, 96), batch_size=4, samples_per_epoch=16)


def fixed_batch(dm):
    item = dm.val_dataloader().dataset[0]
    return {k: v[None, :, :128, :128] for k, v in item.items() if k != "name"}


def test_two_epochs_lower_the_training_loss(tmp_path, datamodule):
    L.seed_everything(0)
    module = DepthCompletionSystem(model="dm_lrn_b0", loss="log_l1", lr=1e-3)
    batch = fixed_batch(datamodule)

    def loss():
        module.eval()
        with torch.no_grad():
            value = float(module.loss(module(batch["rgb"], batch["depth"]), batch["gt"])[0])
        module.train()
        return value

    before = loss()
    trainer(tmp_path, limit_val_batches=0).fit(module, datamodule)
    after = loss()
    assert after < 0.75 * before, (before, after)


def test_validation_logs_the_indoor_metrics_and_checkpoint_round_trip(tmp_path, datamodule):
    L.seed_everything(0)
    module = DepthCompletionSystem(model="lrn_b0", loss={"log_l1": 1.0, "l1": 0.5}, lr=1e-3)
    t = trainer(tmp_path, max_epochs=1, limit_train_batches=2)
    t.fit(module, datamodule)
    logged = t.callback_metrics
    for key in ("val/rmse", "val/mae", "val/rmse_masked", "val/mae_masked", "val/delta_1.05",
                "val/delta_1.25^3", "val/rel", "val/ssim", "train/log_l1", "train/l1"):
        assert key in logged, key
    assert float(logged["val/rmse"]) > 0
    path = tmp_path / "round_trip.ckpt"
    t.save_checkpoint(path)
    restored = DepthCompletionSystem.load_from_checkpoint(path)
    assert restored.hparams.model == "lrn_b0" and restored.hparams.loss == {"log_l1": 1.0, "l1": 0.5}
    batch = fixed_batch(datamodule)
    module.eval(), restored.eval()
    with torch.no_grad():
        torch.testing.assert_close(restored(batch["rgb"], batch["depth"]),
                                   module(batch["rgb"], batch["depth"]), rtol=0, atol=0)


def test_test_metrics_are_deterministic(tmp_path, datamodule):
    L.seed_everything(0)
    module = DepthCompletionSystem(model="lrn_b0")
    first = trainer(tmp_path).test(module, datamodule, verbose=False)
    second = trainer(tmp_path).test(module, datamodule, verbose=False)
    assert first == second and "test/rmse" in first[0]


def test_median_alignment_uses_the_sensor_scale(datamodule):
    module = DepthCompletionSystem(model="lrn_b0", align_median=True).eval()
    batch = fixed_batch(datamodule)
    with torch.no_grad():
        log_depth = module.infer(batch["rgb"], batch["depth"])
    valid = batch["depth"] > 0
    assert float(log_depth[valid].median()) == pytest.approx(
        float(batch["depth"][valid].log().median()), abs=5e-3)


def test_predict_step_returns_metres(datamodule):
    module = DepthCompletionSystem(model="lrn_b0").eval()
    batch = fixed_batch(datamodule)
    with torch.no_grad():
        out = module.predict_step(batch, 0)
        torch.testing.assert_close(out["depth"], module(batch["rgb"], batch["depth"]).exp())


@pytest.mark.parametrize("name", ["adam", "adamw"])
def test_optimizer_weight_decay_is_coupled_for_adam_and_decoupled_for_adamw(name):
    lr, decay = 1e-3, 0.1
    module = DepthCompletionSystem(model="lrn_b0", lr=lr, weight_decay=decay, optimizer=name)
    optimizer = module.configure_optimizers()
    assert type(optimizer) is {"adam": torch.optim.Adam, "adamw": torch.optim.AdamW}[name]
    params = [p for group in optimizer.param_groups for p in group["params"]][:4]  # the others have no grad
    before = [p.detach().clone() for p in params]
    for p in params:
        p.grad = torch.zeros_like(p)
    optimizer.step()
    for old, p in zip(before, params):
        if name == "adamw":  # decoupled: the weights shrink by lr * decay, the zero gradient moves nothing
            expected = old * (1 - lr * decay)
        else:  # coupled: the gradient is decay * w, and Adam's first step moves each weight by lr * sign
            expected = old - lr * old.sign() * (decay * old.abs()) / (decay * old.abs() + 1e-8)
        torch.testing.assert_close(p.detach(), expected, rtol=1e-5, atol=1e-7)


def test_an_unknown_optimizer_names_the_choices():
    with pytest.raises(ValueError, match=r"unknown optimizer 'sgd'; choose one of \['adam', 'adamw'\]"):
        DepthCompletionSystem(model="lrn_b0", optimizer="sgd")


def test_the_optimizer_is_fused_adam_with_plain_adams_updates():
    """On the CPU the fused kernel runs, and its steps equal the per-parameter Adam's."""
    torch.manual_seed(0)
    module = DepthCompletionSystem(model="lrn_b0", lr=1e-3, weight_decay=1e-2)
    fused = module.configure_optimizers()
    assert fused.defaults["fused"] is True
    copies = [[p.detach().clone().requires_grad_() for p in group["params"]] for group in fused.param_groups]
    plain = torch.optim.Adam([{"params": c, "lr": group["lr"]} for c, group in zip(copies, fused.param_groups)],
                             betas=(0.9, 0.999), weight_decay=1e-2, foreach=False)
    params = [p for group in fused.param_groups for p in group["params"]]
    copies = [q for c in copies for q in c]
    for _ in range(3):
        for p, q in zip(params, copies):
            p.grad = torch.randn_like(p)
            q.grad = p.grad.clone()
        fused.step()
        plain.step()
    for p, q in zip(params, copies):
        torch.testing.assert_close(p, q, rtol=1e-6, atol=1e-7)


def test_fused_adam_is_supported_where_torchs_fused_step_runs():
    assert fused_adam_supported([torch.zeros(2), torch.zeros(3, dtype=torch.float64)])  # the CPU kernel
    assert not fused_adam_supported([torch.zeros(2), torch.zeros(2, device="meta")])  # a device it lacks
    assert not fused_adam_supported([torch.zeros(2, dtype=torch.int64)])  # not floating point
    if torch.cuda.is_available():
        assert fused_adam_supported([torch.zeros(2, device="cuda")])


class GradientNorms(L.Callback):
    """Records the total gradient norm that each optimiser step took (after Lightning's clipping)."""

    def __init__(self):
        self.norms = []

    def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
        grads = [p.grad for p in module.parameters() if p.grad is not None]
        self.norms.append(float(torch.linalg.vector_norm(torch.stack([g.float().norm() for g in grads]))))


@pytest.mark.parametrize("channels_last", [False, True])
def test_a_clipped_fit_trains_under_every_precision(tmp_path, sample_datamodule, precision, channels_last):
    """Mixed precision with gradient clipping takes the plain Adam (Lightning refuses the fused one
    there); fp32 keeps the fused step. Either way the clipped gradients reach the step."""
    from dmzoo.precision import default_precision

    L.seed_everything(0)
    module = DepthCompletionSystem(model="lrn_b0", lr=1e-3, channels_last=channels_last)
    before = [p.detach().clone() for p in module.parameters()]
    norms = GradientNorms()
    t = trainer(tmp_path, max_steps=2, limit_val_batches=0, precision=default_precision(),
                gradient_clip_val=1e-3, callbacks=[norms])
    t.fit(module, sample_datamodule())
    assert t.precision == precision and t.global_step == 2
    assert t.optimizers[0].defaults["fused"] is (True if precision == "32-true" else None)
    assert len(norms.norms) == 2 and all(0 < n <= 1e-3 * (1 + 1e-3) for n in norms.norms), norms.norms
    assert all(not torch.equal(a, b) for a, b in zip(before, module.parameters()) if b.requires_grad)
    kernel = next(p for p in module.model.parameters() if p.dim() == 4 and p.shape[1] > 1 and p.shape[-1] > 1)
    assert kernel.is_contiguous(memory_format=torch.channels_last) is channels_last


def test_fused_adam_without_clipping_under_mixed_precision(tmp_path, sample_datamodule):
    """Only clipping rules the fused step out: bf16-mixed without it keeps the fused kernel."""
    module = DepthCompletionSystem(model="lrn_b0")
    t = trainer(tmp_path, max_steps=1, limit_val_batches=0, precision="bf16-mixed")
    t.fit(module, sample_datamodule())
    assert t.optimizers[0].defaults["fused"] is True


def test_a_fused_run_resumes_clipped_under_mixed_precision_with_the_plain_step(tmp_path, sample_datamodule):
    """A checkpoint's optimiser state carries its kernel flag: resuming keeps this run's choice."""
    L.seed_everything(0)
    first = trainer(tmp_path, max_steps=1, limit_val_batches=0)
    first.fit(DepthCompletionSystem(model="lrn_b0"), sample_datamodule())
    path = tmp_path / "fused.ckpt"
    first.save_checkpoint(path)
    assert torch.load(path, weights_only=True)["optimizer_states"][0]["param_groups"][0]["fused"] is True
    resumed = trainer(tmp_path, max_steps=2, limit_val_batches=0, precision="bf16-mixed", gradient_clip_val=1.0)
    resumed.fit(DepthCompletionSystem(model="lrn_b0"), sample_datamodule(), ckpt_path=path)
    assert resumed.global_step == 2
    assert all(group["fused"] is None for group in resumed.optimizers[0].param_groups)
    assert resumed.optimizers[0].state  # Adam's moments came back from the checkpoint


@pytest.mark.parametrize("eval_fp32", [True, False])
def test_evaluation_prints_the_same_numbers_under_every_precision(tmp_path, sample_datamodule, eval_fp32):
    """With ``eval_fp32`` (the default) a bf16-mixed trainer validates in float32: the same numbers
    as a 32-true one, to the bit; without it, bf16's rounding shows."""
    L.seed_everything(0)
    module = DepthCompletionSystem(model="lrn_b0", eval_fp32=eval_fp32)
    results = {p: trainer(tmp_path, precision=p).validate(module, sample_datamodule(), verbose=False)[0]
               for p in ("32-true", "bf16-mixed")}
    fp32, bf16 = results["32-true"], results["bf16-mixed"]
    assert set(fp32) == set(bf16) and "val/rmse" in fp32
    if eval_fp32:
        assert fp32 == bf16
    else:
        assert fp32["val/rmse"] != bf16["val/rmse"]
        assert bf16["val/rmse"] == pytest.approx(fp32["val/rmse"], rel=2e-2)
