"""Pretrained tags of every source, their licences, other projects' checkpoint formats, Drive downloads.

The comparison models' Google-Drive tags are tested on a tiny :class:`ComparisonNet` registered
for each test under a name of its own (and removed after), with gdown faked through
``sys.modules``: no test needs gdown or the network.
"""
import importlib.util
import sys
import types
from pathlib import Path

import pytest
import torch
from torch import nn
from torch.nn import functional as F

import dmzoo
from dmzoo.checkpoint_io import UnsafeCheckpointError
from dmzoo.cli import main
from dmzoo.models import DMLRN, DRIVE_TAGS, HUB_TAGS, PRETRAINED, ComparisonNet, DriveTag
from dmzoo.models import registry
from dmzoo.models.weights import read_model_weights, strip_data_parallel

ROOT = Path(__file__).resolve().parents[1]
TINY = "tiny_comparison_for_tag_tests"
FILE_ID = "1TinyFileIdForTests"


class TinyNet(ComparisonNet):
    """Two convolutions and a batch norm: small enough to save and load in milliseconds."""

    family = "Tiny"
    paper = "a test network"
    code_licence = "BSD-3-Clause"
    weights_licence = "CC0-1.0"
    main_output = "depth"

    def __init__(self, width: int = 4, **kwargs) -> None:
        super().__init__(**kwargs)
        self.conv = nn.Conv2d(4, width, 3, padding=1)
        self.bn = nn.BatchNorm2d(width)
        self.head = nn.Conv2d(width, 1, 1)

    def official(self, rgb, depth, mask):
        return {"depth": F.softplus(self.head(self.bn(self.conv(torch.cat([rgb, depth], 1)))))}


@pytest.fixture
def tiny(monkeypatch, tmp_path):
    """``TINY`` registered, with a Drive tag ``TINY.kitti`` (file id ``FILE_ID``) and an empty hub cache."""
    registry.register_model(TINY)(lambda pretrained=False, **overrides: TinyNet(**overrides))
    tag = DriveTag(TINY, "kitti", "final.pth.tar", "CC0-1.0", "nothing", "https://example.org", file_id=FILE_ID)
    monkeypatch.setitem(DRIVE_TAGS, tag.name, tag)
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    yield tag
    registry._MODELS.pop(TINY)


def seeded_state_dict(width: int = 4) -> dict[str, torch.Tensor]:
    torch.manual_seed(0)
    model = TinyNet(width)
    for buffer in (model.bn.running_mean, model.bn.running_var):
        buffer.uniform_(0.5, 1.5)
    return model.state_dict()


def prefixed(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``state`` as ``nn.DataParallel(model).state_dict()`` names it."""
    return {f"module.{k}": v for k, v in state.items()}


def assert_holds(model: nn.Module, state: dict[str, torch.Tensor]) -> None:
    loaded = model.state_dict()
    assert loaded.keys() == state.keys() and all(torch.equal(loaded[k], state[k]) for k in state)


FORMATS = {  # name -> (file content from a state dict, the source read_model_weights reports)
    "state_dict with the training state": (lambda s: {"state_dict": s, "epoch": 28, "best_prec": 0.8,
                                                      "optimizer": {"state": {}, "param_groups": []}}, "release"),
    "state_dict from DataParallel": (lambda s: {"state_dict": prefixed(s), "epoch": 60, "best epoch": 41,
                                                "arch": "mod", "loss": 802.0}, "release"),
    "net (MSG-CHN's trainer)": (lambda s: {"net": s, "epoch": 28, "net_type": "network",
                                           "lr_scheduler": {"step_size": 5}, "stats": {"train_loss": [1.0]}},
                                "release"),
    "model_state_dict list (Huang et al.'s agent)": (lambda s: {"model_state_dict": [s, {"unet.w": torch.ones(1)}],
                                                                "opt_state_dict": [{}, {}], "epoch": 100,
                                                                "config": {"in_channel": (9, 1)}}, "release"),
    "plain state dict from DataParallel": (prefixed, "state_dict"),
}


@pytest.mark.parametrize("form", FORMATS)
def test_release_checkpoint_formats_load_strictly(tiny, tmp_path, form):
    make, source = FORMATS[form]
    state = seeded_state_dict()
    torch.save(make(state), tmp_path / "release.pth")
    assert read_model_weights(tmp_path / "release.pth", TINY).source == source
    assert_holds(dmzoo.create_model(TINY, checkpoint_path=tmp_path / "release.pth"), state)


def test_the_data_parallel_prefix_goes_only_where_every_key_has_it():
    state = {"module.weight": torch.ones(1), "bias": torch.zeros(1)}
    assert strip_data_parallel(state) is state
    assert list(strip_data_parallel({"module.a.weight": torch.ones(1)})) == ["a.weight"]


def test_a_pickled_module_is_refused_with_the_release_file_to_use(tiny, tmp_path):
    torch.save(TinyNet(), tmp_path / "final_model.pth")  # what torch.save(net) writes: needs a full unpickle
    with pytest.raises(UnsafeCheckpointError) as error:
        dmzoo.create_model(TINY, checkpoint_path=tmp_path / "final_model.pth")
    message = str(error.value)
    assert str(tmp_path / "final_model.pth") in message and "TinyNet" in message
    assert (f"The {TINY} weights its authors released: final.pth.tar (tag {TINY}.kitti: "
            f"https://drive.google.com/file/d/{FILE_ID}); create_model('{TINY}.kitti', pretrained=True)") in message
    # A model without released weights gets the generic advice alone.
    with pytest.raises(UnsafeCheckpointError) as error:
        read_model_weights(tmp_path / "final_model.pth", "no_such_model")
    assert str(error.value).endswith("re-save its state_dict.")


def fake_gdown(monkeypatch, payload=None, listing=(), error=None):
    """A ``gdown`` module in ``sys.modules`` that writes ``payload``; returns the calls it got."""
    calls = []

    def download(url=None, output=None, quiet=False, id=None, **kwargs):
        calls.append(("download", id, quiet))
        if error is not None:
            raise error
        Path(output).write_bytes(payload)
        return output

    def download_folder(url=None, id=None, output=None, quiet=False, skip_download=False, **kwargs):
        calls.append(("folder", id, skip_download))
        return [types.SimpleNamespace(id=file_id, path=path, local_path=f"/nowhere/{path}")
                for file_id, path in listing]

    monkeypatch.setitem(sys.modules, "gdown", types.SimpleNamespace(download=download, download_folder=download_folder))
    return calls


def file_bytes(tmp_path, content) -> bytes:
    torch.save(content, tmp_path / "content.pth")
    return (tmp_path / "content.pth").read_bytes()


def test_a_drive_tag_downloads_once_with_progress_and_loads(tiny, monkeypatch, tmp_path):
    state = seeded_state_dict()
    calls = fake_gdown(monkeypatch, file_bytes(tmp_path, {"state_dict": prefixed(state), "epoch": 3}))
    first = dmzoo.create_model(f"{TINY}.kitti", pretrained=True)
    second = dmzoo.create_model(f"{TINY}.kitti", pretrained=True)
    assert calls == [("download", FILE_ID, False)]  # once, quiet=False: gdown's progress bar
    assert sorted(p.name for p in (tmp_path / "hub" / "checkpoints").iterdir()) == [f"dmzoo_{TINY}.kitti.pth"]
    assert_holds(first, state) and assert_holds(second, state)
    # Once cached, gdown is not needed any more.
    monkeypatch.setitem(sys.modules, "gdown", None)
    assert_holds(dmzoo.create_model(f"{TINY}.kitti", pretrained=True), state)


@pytest.mark.parametrize("served", ["a web page", "truncated", "another model's weights"])
def test_a_wrong_drive_download_is_never_cached(tiny, monkeypatch, tmp_path, served):
    good = file_bytes(tmp_path, {"state_dict": seeded_state_dict()})
    payload = {"a web page": b"<html>Google Drive - Virus scan warning</html>", "truncated": good[: len(good) // 2],
               "another model's weights": file_bytes(tmp_path, {"state_dict": seeded_state_dict(width=8)})}[served]
    fake_gdown(monkeypatch, payload)
    with pytest.raises(RuntimeError, match=rf"the file downloaded from https://drive.google.com/file/d/{FILE_ID} is "
                                           rf"not a usable {TINY} checkpoint, so it was not cached .*checkpoint_path="):
        dmzoo.create_model(f"{TINY}.kitti", pretrained=True)
    assert list((tmp_path / "hub" / "checkpoints").iterdir()) == []  # no entry, no partial file


def test_offline_a_drive_tag_says_how_to_pass_the_file(tiny, monkeypatch, tmp_path):
    fake_gdown(monkeypatch, error=ConnectionError("Failed to resolve 'drive.google.com'"))
    with pytest.raises(RuntimeError, match=rf"could not download the {TINY}.kitti weights \(final.pth.tar\) from "
                                           rf"https://drive.google.com/file/d/{FILE_ID} \(ConnectionError: .*\)\. "
                                           rf"Download that file by other means and pass it: dmzoo.create_model\("
                                           rf"'{TINY}', checkpoint_path=<the file final.pth.tar of "):
        dmzoo.create_model(f"{TINY}.kitti", pretrained=True)
    assert list((tmp_path / "hub" / "checkpoints").iterdir()) == []


def test_without_gdown_a_drive_tag_names_the_extra(tiny, monkeypatch):
    monkeypatch.setitem(sys.modules, "gdown", None)  # import gdown raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'dmzoo\[drive\]'.*checkpoint_path="):
        dmzoo.create_model(f"{TINY}.kitti", pretrained=True)


def test_a_folder_release_picks_the_one_matching_file(tiny, monkeypatch, tmp_path):
    tag = DriveTag(TINY, "folder", "model_best_epoch*.pth.tar", "CC0-1.0", "nothing", "https://example.org",
                   folder_id="1Folder")
    monkeypatch.setitem(DRIVE_TAGS, tag.name, tag)
    state = seeded_state_dict()
    listing = [("1Erf", "erfnet_pretrained.pth"), ("1Best", "kitti/model_best_epoch_41.pth.tar")]
    calls = fake_gdown(monkeypatch, file_bytes(tmp_path, {"state_dict": state}), listing)
    assert_holds(dmzoo.create_model(tag.name, pretrained=True), state)
    assert calls == [("folder", "1Folder", True), ("download", "1Best", False)]
    (tmp_path / "hub" / "checkpoints" / f"dmzoo_{tag.name}.pth").unlink()
    fake_gdown(monkeypatch, b"", listing[:1])
    with pytest.raises(RuntimeError, match=r"0 files of the Drive folder match 'model_best_epoch\*.pth.tar' "
                                           r"\(it holds erfnet_pretrained.pth\)"):
        dmzoo.create_model(tag.name, pretrained=True)


def test_a_drive_tag_has_exactly_one_drive_id():
    with pytest.raises(ValueError, match="exactly one of file_id and folder_id"):
        DriveTag("m", "t", "f.pth", "MIT", "x", "https://example.org", file_id="a", folder_id="b")


def test_the_three_drive_tags_and_their_sources():
    assert {n: (t.file_id or t.folder_id, t.file) for n, t in DRIVE_TAGS.items()} == {
        "msg_chn.kitti": ("15u4MP3y4MtTk2ile-bwX8Ff2qdufCgxf", "final.pth.tar"),
        "van_gansbeke2019.kitti": ("1U7dvH4sC85KRVuV19fRpaMzJjE-m3D9x", "model_best_epoch*.pth.tar"),
        "huang2019.mp3d": ("1gmQS2mkIs9KO4m-eTI1zfTnXiqNQYbTp", "*.pt")}
    assert DRIVE_TAGS["msg_chn.kitti"].url == "https://drive.google.com/file/d/15u4MP3y4MtTk2ile-bwX8Ff2qdufCgxf"
    assert DRIVE_TAGS["huang2019.mp3d"].url == "https://drive.google.com/drive/folders/1gmQS2mkIs9KO4m-eTI1zfTnXiqNQYbTp"
    assert not set(DRIVE_TAGS) & (set(PRETRAINED) | set(HUB_TAGS))


def test_list_models_gives_each_weights_licence():
    licences = dmzoo.list_models(pretrained=True, licences=True)
    assert list(licences) == dmzoo.list_models(pretrained=True)
    assert licences["dm_lrn_b4.mp3d"] == "MPL-2.0" and licences["prompt_da_vitl.hf"] == "Apache-2.0"
    assert licences["van_gansbeke2019.kitti"] == "CC BY-NC 4.0 (non-commercial)"
    assert licences["msg_chn.kitti"] == "unstated (the repository's code is Apache-2.0)"
    assert licences["huang2019.mp3d"] == "unstated (the repository's code is MIT)"
    assert dmzoo.list_models("lrn_b4.*", pretrained=True, licences=True) == {
        "lrn_b4.mp3d": "MPL-2.0", "lrn_b4.mp3d_berhu": "MPL-2.0"}
    assert all(t.licence == DMLRN.weights_licence for t in PRETRAINED.values())
    assert dmzoo.pretrained_info("msg_chn.kitti") is DRIVE_TAGS["msg_chn.kitti"]
    assert dmzoo.pretrained_info("dm_lrn_b4.mp3d").trained_on.startswith("Matterport3D")
    with pytest.raises(ValueError, match="pass pretrained=True too"):
        dmzoo.list_models(licences=True)
    with pytest.raises(ValueError, match="unknown pretrained tag 'dm_lrn_b4.kitti'; tags: dm_lrn_b0.mp3d"):
        dmzoo.pretrained_info("dm_lrn_b4.kitti")


def test_every_drive_tag_names_a_registered_model_with_its_licence():
    """FAILS until huang2019, van_gansbeke2019 and msg_chn are merged (their ports register them).

    Each Drive tag's model must be registered, and the licence the tag states must be its model
    class's ``weights_licence`` (what the README's model table shows).
    """
    registered = set(dmzoo.list_models())
    assert sorted(t.model for t in DRIVE_TAGS.values() if t.model not in registered) == []
    for tag in DRIVE_TAGS.values():
        assert type(dmzoo.create_model(tag.model)).weights_licence == tag.licence, tag.name


def test_dmzoo_models_prints_names_or_tags_with_licences(capsys):
    assert main(["models", "lrn_b*"]) == 0
    assert capsys.readouterr().out.split() == [f"lrn_b{b}" for b in range(5)]
    assert main(["models", "--pretrained", "*.kitti"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == ["msg_chn.kitti", "van_gansbeke2019.kitti"]
    assert "licence: CC BY-NC 4.0 (non-commercial); trained on KITTI depth completion" in lines[1]
    assert lines[1].endswith("https://drive.google.com/drive/folders/1U7dvH4sC85KRVuV19fRpaMzJjE-m3D9x")


def model_table(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "scripts"))  # the script imports its neighbour generated_block
    spec = importlib.util.spec_from_file_location("model_table", ROOT / "scripts" / "model_table.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    return script


def test_the_model_table_row_of_a_comparison_model_has_both_licences(tiny, monkeypatch):
    script = model_table(monkeypatch)
    count = sum(p.numel() for p in TinyNet().parameters()) / 1e6
    assert script.row(TINY) == (f"| `{TINY}` | Tiny (a test network) | — | — | {count:.3f} | — | MIT (port of "
                                f"BSD-3-Clause code) | CC0-1.0 | `{TINY}.kitti` (Drive) |")
    monkeypatch.delitem(DRIVE_TAGS, f"{TINY}.kitti")  # no trained weights: no weights licence either
    assert script.row(TINY).endswith("| MIT (port of BSD-3-Clause code) | — | — |")


def test_the_readme_model_table_lists_every_registered_model(monkeypatch):
    """Run ``make model-table`` when this fails (a model was added); docs/models.md holds the same block."""
    script = model_table(monkeypatch)
    readme = (ROOT / "README.md").read_text()
    block = readme[readme.index(script.START):readme.index(script.END)]
    assert script.HEADER[0] in block
    assert [name for name in dmzoo.list_models() if f"| `{name}` |" not in block] == []
    assert "| `dm_lrn_b4` | DM-LRN (Senushkin et al.) |" in block and \
        "| MIT | MPL-2.0 | `dm_lrn_b4.mp3d`, `dm_lrn_b4.mp3d_berhu` |" in block
