"""The zoo_compare recipe: one protocol for every model, ground truth or held-out sensor readings."""
import re

import lightning as L
import pytest
import torch

from dmzoo import DepthCompletionSystem
from dmzoo import create_model as dmzoo_create
from dmzoo.baselines import nearest_fill
from dmzoo.recipes import zoo_compare
from dmzoo.recipes.zoo_compare import Candidate, build_datamodule, evaluate, load_frames
from fixtures.captures import write_redwood


def metric_columns(table: str) -> list[str]:
    """The table's rows without the forward-time column, the only one that varies between runs."""
    return [line.rsplit("|", 2)[0] for line in table.splitlines() if line.startswith("| ")]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A dmzoo checkpoint of an untrained lrn_b0 (weights as a fine-tune would leave them)."""
    L.seed_everything(0)
    module = DepthCompletionSystem(model="lrn_b0")
    path = tmp_path_factory.mktemp("ckpt") / "lrn_b0.ckpt"
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
                "pytorch-lightning_version": L.__version__}, path)
    return path


class Spy:
    """A candidate's completion that records the depth it was given (nearest fill of it)."""

    def __init__(self):
        self.inputs = []

    def __call__(self, rgb, depth):
        self.inputs.append(depth.clone())
        return nearest_fill(depth)


@pytest.mark.slow  # two runs of lrn_b0 on the sample's whole held-out region: about 25 s on 2 busy cores
def test_sample_uses_its_ground_truth_and_prints_the_same_table_twice(tmp_path, checkpoint, capsys):
    argv = ["--models", "nearest_fill", str(checkpoint), "--out", str(tmp_path), "--max-frames", "1"]
    first = zoo_compare.main(argv)
    second = zoo_compare.main(argv)
    assert metric_columns(first) == metric_columns(second)
    assert "Scored against the dataset's ground truth" in first and "1 test frame(s)" in first
    rows = metric_columns(first)
    assert rows[1].startswith("| nearest_fill | 0.000 |") and "lrn_b0.ckpt (lrn_b0) | 4.126 |" in rows[2]
    assert (tmp_path / "zoo_compare.png").stat().st_size > 0
    assert (tmp_path / "results.csv").read_text().startswith("model,")
    # nearest_fill's number is the recipe's own: the same as filling the frames by hand.
    frames, holdout = load_frames(build_datamodule("sample"), max_frames=1)
    assert not holdout
    rows_by_hand, _ = evaluate([Candidate("fill", lambda rgb, depth: nearest_fill(depth), 0)], frames, "indoor")
    assert f"{rows_by_hand['fill']['rmse_masked']:.4f}" in rows[1]


def test_a_capture_without_ground_truth_is_scored_on_held_out_readings(tmp_path):
    capture = write_redwood(tmp_path / "capture", frames=10)
    datamodule = build_datamodule("folder", capture.root, "redwood", seed=3)
    frames, holdout = load_frames(datamodule)
    assert holdout and len(frames) == 1
    spies = {"a": Spy(), "b": Spy()}
    rows, _ = evaluate([Candidate(label, spy, 0) for label, spy in spies.items()], frames, "indoor")
    sensor = datamodule.build_dataset("test").source.load(0).sensor
    for frame in frames:
        hidden = frame.target[0, 0] > 0
        # Held-out pixels: valid sensor readings, with their sensor value, missing from the input.
        assert hidden.any() and (frame.depth[0, 0][hidden] == 0).all()
        torch.testing.assert_close(frame.target[0, 0][hidden], torch.from_numpy(sensor)[hidden])
        assert (frame.depth[0, 0] > 0).sum() > 0
    for spy in spies.values():  # both models saw the same input, zero at every held-out pixel
        assert len(spy.inputs) == 1 and torch.equal(spy.inputs[0], frames[0].depth)
    assert rows["a"] == rows["b"] | {"ms_per_frame": rows["a"]["ms_per_frame"]}
    again, _ = load_frames(build_datamodule("folder", capture.root, "redwood", seed=3))
    assert torch.equal(again[0].target, frames[0].target)  # seeded: the same pixels on every run


def test_capture_table_says_it_used_held_out_readings(tmp_path, capsys):
    capture = write_redwood(tmp_path / "capture", frames=10)
    table = zoo_compare.main(["--data", "folder", "--root", str(capture.root), "--layout", "redwood",
                              "--models", "nearest_fill", "--out", str(tmp_path / "out")])
    assert "held-out sensor readings" in table and "felzenszwalb emulator, seed 0" in table
    assert re.search(r"\| nearest_fill \| 0\.000 \| \d+\.\d{4} \|", table)


def test_a_model_without_weights_is_refused_with_the_way_out():
    with pytest.raises(ValueError, match="'lrn_mask_b0' has no trained weights.*pretrained tag or a checkpoint"):
        zoo_compare.resolve_model("lrn_mask_b0")
    with pytest.raises(ValueError, match=r"^--models 'nope': unknown model 'nope'; registered models: dm_lrn_b0, .*; "
                                         r"or nearest_fill, or MODEL=FILE$"):
        zoo_compare.resolve_model("nope")


def test_a_release_file_of_a_comparison_model_is_a_candidate(tmp_path):
    torch.manual_seed(0)
    li = dmzoo_create("msg_chn").eval()
    path = tmp_path / "final.pth.tar"
    torch.save({"net": {f"module.{k}": v for k, v in li.state_dict().items()}, "epoch": 28}, path)
    candidate = zoo_compare.resolve_model(f"msg_chn={path}")
    assert candidate.label == "msg_chn (final.pth.tar)" and candidate.parameters == 363_971
    rgb, depth = torch.rand(1, 3, 24, 40), 1 + torch.rand(1, 1, 24, 40)
    with torch.no_grad():
        torch.testing.assert_close(candidate.complete(rgb, depth), li(rgb, depth).exp())
    with pytest.raises(ValueError, match="'nope' is not a model"):
        zoo_compare.resolve_model(f"nope={path}")
