"""The authors' function and checkpoints: dmzoo against outputs of the authors' own code.

``data/authors_reference`` holds, for five models, the key list of the authors' state dict,
fixed inputs at three sizes and what the authors' model computed on them with weights given by
a rule of each key (below). A checkpoint in the authors' format is built from the key list and
the rule, loaded through ``create_model(checkpoint_path=...)``, and must reproduce their output
to ``1e-4`` of its largest value at every size.
"""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import dmzoo
from dmzoo.checkpoint_io import CheckpointError
from dmzoo.models import DRIVE_TAGS, PRETRAINED
from dmzoo.models.authors import authors_key, convert_authors_state_dict

REFERENCE = Path(__file__).parent / "data" / "authors_reference"
MODELS = ["lrn_b0", "lrn_b4", "lrn_mask_b4", "dm_lrn_b0", "dm_lrn_b4"]


@pytest.mark.parametrize("name", MODELS)
def test_dmzoo_computes_the_authors_function(name, authors_inputs, authors_files):
    model = dmzoo.create_model(name, checkpoint_path=authors_files / f"{name}.pth").eval()
    expected = torch.load(REFERENCE / f"outputs_{name}.pt")
    for size, x in authors_inputs.items():
        with torch.no_grad():
            out = model(x["rgb"], x["depth"])
        reference = expected[size]
        assert out.shape == reference.shape, size
        error = float((out - reference).abs().max() / reference.abs().max())
        assert error <= 1e-4, f"{name} at {size}: relative error {error:.2e}"


def test_the_timm_build_is_another_function(authors_inputs, authors_state_dict):
    # Same parameter count, other function: why the reference outputs are the judge.
    model = dmzoo.create_model("lrn_b0", build="timm").eval()
    x, reference = authors_inputs["96x128"], torch.load(REFERENCE / "outputs_lrn_b0.pt")["96x128"]
    state = convert_authors_state_dict(authors_state_dict("lrn_b0"),
                                       dmzoo.create_model("lrn_b0"))
    with pytest.raises(RuntimeError):  # the timm build has no 7x7 stem
        model.load_state_dict(state)
    with torch.no_grad():
        assert float((model(x["rgb"], x["depth"]) - reference).abs().max()) > 1e-2


def _dmzoo_to_authors(key: str, stages: list[int]) -> str:
    """dmzoo's encoder block keys in efficientnet_pytorch's naming (the inverse rename)."""
    match = re.match(r"^encoder\.blocks\.(\d+)\.(\d+)\.(.*)$", key)
    stage, index, rest = int(match[1]), int(match[2]), match[3]
    parts = ({"conv_dw": "_depthwise_conv", "bn1": "_bn1", "conv_pw": "_project_conv",
              "bn2": "_bn2"} if stage == 0 else
             {"conv_pw": "_expand_conv", "bn1": "_bn0", "conv_dw": "_depthwise_conv",
              "bn2": "_bn1", "conv_pwl": "_project_conv", "bn3": "_bn2"})
    part, leaf = rest.rsplit(".", 1)
    part = {"se.conv_reduce": "_se_reduce", "se.conv_expand": "_se_expand"}.get(part) or parts[part]
    return f"backbone._blocks.{sum(stages[:stage]) + index}.{part}.{leaf}"


@pytest.mark.parametrize("backbone", [1, 2, 3])
def test_every_encoder_key_of_b1_to_b3_has_its_authors_name(backbone):
    model = dmzoo.create_model(f"dm_lrn_b{backbone}")
    stages = [len(s) for s in model.encoder.blocks]
    blocks = [k for k in model.state_dict() if k.startswith("encoder.blocks.")]
    for key in blocks:
        assert authors_key(_dmzoo_to_authors(key, stages), stages) == key
    # The flat block list has the length that the authors' last tap counts.
    assert sum(stages) == model.encoder.taps[-1]


def test_the_three_checkpoint_formats_load(tmp_path, authors_inputs, authors_files):
    reference = torch.load(REFERENCE / "outputs_dm_lrn_b0.pt")["96x128"]
    x = authors_inputs["96x128"]
    ckpt = tmp_path / "converted.ckpt"
    result = subprocess.run([sys.executable, "-m", "dmzoo.cli", "convert",
                             str(authors_files / "dm_lrn_b0.pth"), str(ckpt)],
                            capture_output=True, text=True, check=False)
    assert result.returncode == 0 and f"wrote {ckpt}" in result.stdout, result.stderr
    plain = tmp_path / "plain.pth"
    torch.save(dmzoo.create_model("dm_lrn_b0", checkpoint_path=ckpt).state_dict(), plain)
    models = [dmzoo.create_model("dm_lrn_b0", checkpoint_path=p) for p in (ckpt, plain)]
    models.append(dmzoo.DepthCompletionSystem.load_from_checkpoint(ckpt).model)
    models.append(dmzoo.DepthCompletionSystem(model="dm_lrn_b0",
                                              init_weights=str(authors_files / "dm_lrn_b0.pth")).model)
    for model in models:
        with torch.no_grad():
            out = model.eval()(x["rgb"], x["depth"])
        assert float((out - reference).abs().max() / reference.abs().max()) <= 1e-4


def test_a_file_of_another_model_names_both(authors_files, tmp_path):
    with pytest.raises(CheckpointError, match="holds dm_lrn_b4 weights, not dm_lrn_b0"):
        dmzoo.create_model("dm_lrn_b0", checkpoint_path=authors_files / "dm_lrn_b4.pth")
    with pytest.raises(CheckpointError, match="holds lrn_mask_b4 weights, not lrn_b4"):
        dmzoo.create_model("lrn_b4", checkpoint_path=authors_files / "lrn_mask_b4.pth")
    plain = tmp_path / "lrn_b0_state.pth"
    torch.save(dmzoo.create_model("lrn_b0").state_dict(), plain)
    with pytest.raises(CheckpointError, match="does not fit this DMLRN: .* keys missing"):
        dmzoo.create_model("dm_lrn_b0", checkpoint_path=plain)


def test_a_crafted_checkpoint_never_runs_code(tmp_path):
    marker = tmp_path / "payload-ran"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    path = tmp_path / "crafted.pth"
    torch.save({"model": {"model.stem.0.weight": torch.zeros(1)}, "extra": Payload()}, path)
    with pytest.raises(CheckpointError, match="posix.system.*weights-only"):
        dmzoo.create_model("dm_lrn_b0", checkpoint_path=path)
    with pytest.raises(CheckpointError, match="posix.system"):
        dmzoo.create_model("dm_lrn_b0", pretrained=str(path))
    assert not marker.exists()


def test_thirteen_pretrained_tags():
    tags = dmzoo.list_models(pretrained=True)
    assert len(PRETRAINED) == 13 and set(tags) == set(PRETRAINED) | set(dmzoo.models.HUB_TAGS) | set(DRIVE_TAGS)
    assert "dm_lrn_b4.mp3d" in tags and "dm_lrn_b4.mp3d_berhu" in tags
    assert "lrn_b4.mp3d_berhu" in tags and "lrn_mask_b4.mp3d" in tags
    assert dmzoo.list_models("dm_lrn_*", pretrained=True) == [
        *(f"dm_lrn_b{b}.mp3d" for b in range(5)), "dm_lrn_b4.mp3d_berhu"]
    assert PRETRAINED["lrn_mask_b4.mp3d"].url.endswith("/v1.0/lrn_b4_mask.pth")
    assert PRETRAINED["dm_lrn_b4.mp3d_berhu"].url.endswith("/v1.0/dm-lrn_b4_berhu.pth")
    # A tag without pretrained=True is the architecture alone, as in timm.
    assert isinstance(dmzoo.create_model("dm_lrn_b0.mp3d"), dmzoo.models.DMLRN)
    with pytest.raises(ValueError, match="unknown pretrained tag 'dm_lrn_b0.kitti'.*dm_lrn_b0.mp3d"):
        dmzoo.create_model("dm_lrn_b0.kitti")


def test_offline_pretrained_tag_names_the_url_and_the_file_option(monkeypatch, tmp_path):
    def offline(url, dst, **kwargs):
        raise OSError("Name or service not known")

    monkeypatch.setattr(torch.hub, "download_url_to_file", offline)
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    with pytest.raises(RuntimeError, match=r"releases/download/v1.0/dm-lrn_b4.pth.*"
                                           r"checkpoint_path='dm-lrn_b4.pth'"):
        dmzoo.create_model("dm_lrn_b4.mp3d", pretrained=True)


def test_a_download_shows_progress_is_checked_and_is_cached_once(monkeypatch, tmp_path, dm_lrn_b0_release):
    from dmzoo.models.pretrained import cached_file

    calls = []

    def download(url, dst, progress=False, **kwargs):
        calls.append((url, progress))
        Path(dst).write_bytes(dm_lrn_b0_release.read_bytes())

    monkeypatch.setattr(torch.hub, "download_url_to_file", download)
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    first = dmzoo.create_model("dm_lrn_b0.mp3d", pretrained=True)
    second = dmzoo.create_model("dm_lrn_b0.mp3d", pretrained=True)
    assert calls == [(PRETRAINED["dm_lrn_b0.mp3d"].url, True)]  # once, with a progress bar
    # Today's cache location, so that files downloaded by earlier versions keep working.
    assert cached_file(PRETRAINED["dm_lrn_b0.mp3d"]) == tmp_path / "checkpoints" / "dmzoo_dm-lrn_b0.pth"
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["dmzoo_dm-lrn_b0.pth"]
    reference = dmzoo.create_model("dm_lrn_b0", checkpoint_path=dm_lrn_b0_release).state_dict()
    for model in (first, second):
        assert all(torch.equal(value, reference[key]) for key, value in model.state_dict().items())


@pytest.mark.parametrize("served", ["truncated", "another model", "a web page"])
def test_a_partial_or_wrong_download_is_never_cached(monkeypatch, tmp_path, dm_lrn_b0_release, authors_state_dict,
                                                     served):
    data = dm_lrn_b0_release.read_bytes()
    if served == "another model":  # lrn_b0's file where dm_lrn_b0's was asked for
        torch.save({"model": authors_state_dict("lrn_b0")}, tmp_path / "other.pth")
        data = (tmp_path / "other.pth").read_bytes()
    payload = {"truncated": data[: len(data) // 2], "another model": data,
               "a web page": b"<html><body>Not Found</body></html>"}[served]
    monkeypatch.setattr(torch.hub, "download_url_to_file", lambda url, dst, **kwargs: Path(dst).write_bytes(payload))
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    with pytest.raises(RuntimeError, match=r"the file downloaded from https://\S+/dm-lrn_b0.pth is not a usable "
                                           r"dm_lrn_b0 checkpoint, so it was not cached .*"
                                           r"checkpoint_path='dm-lrn_b0.pth'"):
        dmzoo.create_model("dm_lrn_b0.mp3d", pretrained=True)
    assert list((tmp_path / "hub" / "checkpoints").iterdir()) == []  # no entry, no partial file


def test_pretrained_tag_loads_the_cached_release_file(monkeypatch, tmp_path, authors_files,
                                                      authors_inputs):
    cache = tmp_path / "checkpoints"
    cache.mkdir()
    (cache / "dmzoo_dm-lrn_b0.pth").write_bytes((authors_files / "dm_lrn_b0.pth").read_bytes())
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    model = dmzoo.create_model("dm_lrn_b0.mp3d", pretrained=True).eval()
    x = authors_inputs["96x128"]
    reference = torch.load(REFERENCE / "outputs_dm_lrn_b0.pt")["96x128"]
    with torch.no_grad():
        assert float((model(x["rgb"], x["depth"]) - reference).abs().max()) <= 1e-4 * float(
            reference.abs().max())
