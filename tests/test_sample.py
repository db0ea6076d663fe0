"""The embedded Middlebury sample and its DataModule."""
import numpy as np
import pytest
import torch
from skimage.data import stereo_motorcycle

from dmzoo import DepthCompletionSystem
from dmzoo.baselines import nearest_fill
from dmzoo.data.sample import MotorcycleDataModule, load_motorcycle


def test_depth_follows_the_calibration():
    rgb, depth = load_motorcycle()
    _, _, disparity = stereo_motorcycle()
    assert rgb.shape == (500, 741, 3) and rgb.dtype == np.uint8
    assert depth.shape == (500, 741) and depth.dtype == np.float32
    y, x = 250, 370
    assert np.isfinite(disparity[y, x])
    # Middlebury calibration (dmzoo.data.sample): depth = baseline * focal / (disparity + doffs), 193.001 mm, 994.978 px, 31.086 px.
    assert depth[y, x] == pytest.approx(193.001 * 994.978 / (disparity[y, x] + 31.086) / 1000, rel=1e-6)
    np.testing.assert_array_equal(depth == 0, ~np.isfinite(disparity))
    assert 2.0 < depth[depth > 0].min() and depth.max() < 5.1


def test_regions_do_not_overlap_and_eval_is_fixed():
    dm = MotorcycleDataModule(crop_size=(64, 80), eval_views=2, emulator="felzenszwalb")
    train_rgb, _ = dm.train_region
    eval_rgb, _ = dm.eval_region
    assert train_rgb.shape[1] + dm.hparams.gap == dm.split_column
    assert train_rgb.shape[1] + dm.hparams.gap + eval_rgb.shape[1] == 741
    a, b = dm.val_dataloader().dataset[1], MotorcycleDataModule(eval_views=2).val_dataloader().dataset[1]
    torch.testing.assert_close(a["depth"], b["depth"], rtol=0, atol=0)
    assert a["depth"].shape == (1, 500, 741 - dm.split_column)
    # The validation and test corruptions differ from each other, and differ between views.
    test_item = dm.test_dataloader().dataset[1]
    assert not torch.equal(a["depth"], test_item["depth"])
    assert not torch.equal(a["depth"], dm.val_dataloader().dataset[0]["depth"])
    # The emulated sensor only removes ground truth: where it has a value, it is the truth.
    seen = a["depth"] > 0
    torch.testing.assert_close(a["depth"][seen], a["gt"][seen])
    assert 0.2 < seen.float().mean() < (a["gt"] > 0).float().mean()


def test_training_items_are_fresh_crops_in_the_batch_convention():
    torch.manual_seed(0)
    dm = MotorcycleDataModule(crop_size=(64, 80), batch_size=3, samples_per_epoch=6)
    batch = next(iter(dm.train_dataloader()))
    assert batch["rgb"].shape == (3, 3, 64, 80) and batch["rgb"].dtype == torch.float32
    assert 0 <= batch["rgb"].min() and batch["rgb"].max() <= 1
    assert batch["depth"].shape == batch["gt"].shape == (3, 1, 64, 80)
    assert len(batch["name"]) == 3
    ds = dm.train_dataloader().dataset
    first, second = ds[0], ds[0]
    assert first["name"] != second["name"] or not torch.equal(first["depth"], second["depth"])


def test_too_large_crop_is_rejected():
    dm = MotorcycleDataModule(crop_size=(600, 80))
    with pytest.raises(ValueError, match="crop_size .* is larger than the motorcycle-train region"):
        dm.train_dataloader()


def test_nearest_fill_takes_the_closest_valid_pixel():
    depth = np.array([[0, 0, 3.0, 0],
                      [1.0, 0, 0, 0],
                      [0, 0, 0, 2.0]], np.float32)
    expected = np.array([[1.0, 3.0, 3.0, 3.0],
                         [1.0, 1.0, 3.0, 2.0],
                         [1.0, 1.0, 2.0, 2.0]], np.float32)
    np.testing.assert_array_equal(nearest_fill(depth), expected)
    batch = torch.from_numpy(np.stack([depth, np.zeros_like(depth)]))[:, None]
    filled = nearest_fill(batch)
    np.testing.assert_array_equal(filled[0, 0].numpy(), expected)
    assert (filled[1] == 0).all()


@pytest.mark.slow
def test_demo_trains_a_fixed_number_of_steps_then_shows_trained_weights(tmp_path, capsys, precision):
    from dmzoo import demo

    rows = demo.main(["--out", str(tmp_path), "--steps", "2", "--model", "lrn_b0"])
    printed = capsys.readouterr().out
    assert f"trained from scratch for 2 steps at {precision}" in printed and "took " in printed
    assert set(rows) == {"LRN-B0", "nearest-fill", "LRN-B0, holes only", "nearest-fill, holes only"}
    assert (tmp_path / "demo.png").is_file()
    checkpoint = tmp_path / "checkpoints" / "last.ckpt"
    assert torch.load(checkpoint, weights_only=False)["global_step"] == 2
    shown = demo.main(["--out", str(tmp_path / "shown"), "--checkpoint", str(checkpoint)])
    assert f"trained weights {checkpoint}, no training" in capsys.readouterr().out
    # the same weights on the same views: the same figures as after training
    assert shown["LRN-B0, holes only"]["rmse"] == pytest.approx(rows["LRN-B0, holes only"]["rmse"], rel=1e-5)
    assert shown["nearest-fill"] == rows["nearest-fill"]


@pytest.mark.slow
def test_demo_starts_the_encoder_from_local_imagenet_weights(tmp_path, capsys):
    import timm

    from dmzoo import demo

    torch.manual_seed(3)
    path = tmp_path / "tf_efficientnet_b0.pth"
    torch.save(timm.create_model("tf_efficientnet_b0").state_dict(), path)
    demo.main(["--out", str(tmp_path / "run"), "--steps", "1", "--pretrained", str(path)])
    assert "trained from ImageNet encoder weights for 1 steps" in capsys.readouterr().out
    saved = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert saved["hyper_parameters"]["pretrained"] == str(path)


def test_one_cycle_schedule_spans_the_fit():
    import lightning as L

    from dmzoo.callbacks import OneCycleSchedule

    layer = torch.nn.Linear(2, 1)
    optimizer = torch.optim.Adam(layer.parameters(), lr=1.0)
    trainer = type("T", (), {"optimizers": [optimizer], "estimated_stepping_batches": 10})()
    schedule = OneCycleSchedule(max_lr=1e-2, pct_start=0.3, final_div_factor=1e3)
    schedule.on_train_start(trainer, None)
    rates = []
    for _ in range(10):
        rates.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        schedule.on_train_batch_end(trainer, None)
    assert rates[0] == pytest.approx(1e-2 / 25)
    assert max(rates) == pytest.approx(1e-2, rel=0.05) and rates.index(max(rates)) in (2, 3)
    assert rates[-1] == pytest.approx(1e-2 / 25 / 1e3)
    assert isinstance(schedule, L.Callback)


@pytest.mark.slow
def test_demo_shows_the_trained_weights_where_they_can_be_had(tmp_path, capsys, planted_cache, monkeypatch):
    from dmzoo import demo

    monkeypatch.setattr(demo, "DEMO_TAG", "dm_lrn_b0.mp3d")  # the planted release file (B4 is slow to run here)
    monkeypatch.setattr(demo, "MotorcycleDataModule", lambda: MotorcycleDataModule(eval_views=1))
    rows = demo.main(["--out", str(tmp_path / "out")])
    printed = capsys.readouterr().out
    assert "DM-LRN-B0 trained weights dm_lrn_b0.mp3d, no training" in printed and "cannot be had" not in printed
    assert not (tmp_path / "out" / "checkpoints").exists() and (tmp_path / "out" / "demo.png").is_file()
    released = DepthCompletionSystem(model="dm_lrn_b0", init_weights=str(planted_cache))
    expected, _ = demo.evaluate(released, MotorcycleDataModule(eval_views=1), "DM-LRN-B0")
    assert rows == expected


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["bf16-mixed"], indirect=True)
def test_demo_offline_says_so_in_one_line_then_trains_from_scratch(tmp_path, capsys, monkeypatch, recwarn, precision):
    from dmzoo import demo

    def offline(url, dst, **kwargs):
        raise OSError("Name or service not known")

    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "empty_hub"))
    monkeypatch.setattr(torch.hub, "download_url_to_file", offline)
    demo.main(["--out", str(tmp_path / "out"), "--steps", "2"])
    printed = capsys.readouterr().out
    notice = [line for line in printed.splitlines() if "cannot be had" in line]
    assert notice == ["The trained dm_lrn_b4.mp3d weights cannot be had here (OSError: Name or service not known); "
                      "training from scratch instead (--checkpoint FILE shows a release file you have)."]
    assert "DM-LRN-B0 trained from scratch for 2 steps at bf16-mixed" in printed
    assert torch.load(tmp_path / "out" / "checkpoints" / "last.ckpt", weights_only=False)["global_step"] == 2
    assert list((tmp_path / "empty_hub" / "checkpoints").iterdir()) == []
    # pytest's own arguments are in sys.argv: dmzoo.run's config mapping drew Lightning's warning
    assert not [w for w in recwarn if "LightningCLI's args parameter" in str(w.message)]
