"""Each comparison model's release files: their formats load through ``create_model``, their tags download.

Each release stores the official state dict its own way (read from the official training code):
Van Gansbeke et al. ``{"state_dict": ..., "epoch", "optimizer", ...}``, with DataParallel's
``module.`` prefix when trained on several GPUs; MSG-CHN's trainer ``{"net": module.-prefixed,
...}`` (and a pickled module, ``final_model.pth``); Huang et al. ``{"model_state_dict": [network,
boundary UNet], ...}``.
"""
import sys
import types
import warnings
from contextlib import nullcontext
from pathlib import Path

import pytest
import torch

import dmzoo
from dmzoo.checkpoint_io import UnsafeCheckpointError
from dmzoo.models import DRIVE_TAGS
from dmzoo.models.comparison import MODEL_CLASSES


def seeded(name: str) -> dict[str, torch.Tensor]:
    torch.manual_seed(1)
    return dmzoo.create_model(name).state_dict()


def release(name: str, state: dict[str, torch.Tensor]) -> dict:
    prefixed = {f"module.{k}": v for k, v in state.items()}
    if name == "van_gansbeke2019":
        return {"state_dict": prefixed, "epoch": 42, "best epoch": 40, "loss": 0.8, "optimizer": {}}
    if name == "msg_chn":
        return {"net": prefixed, "epoch": 28, "net_type": "DataParallel", "optimizer": {}, "lr_scheduler": {}}
    return {"epoch": 99, "config": {}, "model_state_dict": [state, {"inc.conv.weight": torch.zeros(1)}],
            "opt_state_dict": [{}, {}]}


@pytest.mark.parametrize("name", sorted(MODEL_CLASSES))
def test_a_release_format_file_loads_strictly_and_computes_the_same(name, tmp_path):
    state = seeded(name)
    path = tmp_path / f"{name}.pth.tar"
    torch.save(release(name, state), path)
    loaded = dmzoo.create_model(name, checkpoint_path=path).eval()
    assert all(torch.equal(loaded.state_dict()[k], v) for k, v in state.items())
    reference = dmzoo.create_model(name)
    reference.load_state_dict(state)
    rgb, depth = torch.rand(1, 3, 37, 45), 1 + torch.rand(1, 1, 37, 45)
    no_guidance = pytest.warns(UserWarning, match="adaptation") if name == "huang2019" else nullcontext()
    with torch.no_grad(), no_guidance:  # Huang et al.'s network says it got no normals or boundaries
        out = loaded(rgb, depth)
    assert out.shape == (1, 1, 37, 45)  # an odd size comes back at its own size
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.testing.assert_close(out, reference.eval()(rgb, depth), rtol=0, atol=0)


def test_another_models_release_file_is_refused_naming_both(tmp_path):
    torch.save(release("msg_chn", seeded("msg_chn")), tmp_path / "final.pth.tar")
    with pytest.raises(Exception, match="does not fit this VanGansbeke2019"):
        dmzoo.create_model("van_gansbeke2019", checkpoint_path=tmp_path / "final.pth.tar")


def test_msg_chn_pickled_module_is_refused_with_the_file_to_use(tmp_path):
    torch.save(dmzoo.create_model("msg_chn"), tmp_path / "final_model.pth")
    with pytest.raises(UnsafeCheckpointError) as error:
        dmzoo.create_model("msg_chn", checkpoint_path=tmp_path / "final_model.pth")
    assert str(tmp_path / "final_model.pth") in str(error.value)
    assert "final.pth.tar" in str(error.value) and "msg_chn.kitti" in str(error.value)


def test_a_drive_tag_of_a_comparison_model_is_cached_once_it_loads(tmp_path, monkeypatch):
    state = seeded("msg_chn")
    torch.save(release("msg_chn", state), tmp_path / "served.pth.tar")
    payload = (tmp_path / "served.pth.tar").read_bytes()
    calls = []

    def download(id=None, output=None, quiet=False, **kwargs):
        calls.append(id)
        Path(output).write_bytes(payload)
        return output

    monkeypatch.setitem(sys.modules, "gdown", types.SimpleNamespace(download=download))
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    model = dmzoo.create_model("msg_chn.kitti", pretrained=True)
    assert calls == [DRIVE_TAGS["msg_chn.kitti"].file_id]
    assert all(torch.equal(model.state_dict()[k], v) for k, v in state.items())
    assert dmzoo.list_models("msg_chn.*", pretrained=True) == ["msg_chn.kitti"]
