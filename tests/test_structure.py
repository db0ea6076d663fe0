"""One registry per extension point, old names that still import (with a warning), import arrows."""
import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

import dmzoo
from dmzoo.data.datamodule import DepthDataModule
from dmzoo.data.emulation import build_emulator, list_emulators, register_emulator
from dmzoo.data.registry import datamodule_class_paths, get_datamodule, list_datamodules, register_datamodule
from dmzoo.data.sources import Discovery, FrameSource, RawSample

SRC = Path(dmzoo.__file__).parent


@pytest.mark.parametrize("module, old, new", [
    ("dmzoo.module", "DepthCompletionModule", "DepthCompletionSystem"),
    ("dmzoo.module", "LossSpec", "CheckedLossSpec"),
    ("dmzoo.models", "DepthCompletionModel", "DepthCompletionNet"),
    ("dmzoo.models.base", "DepthCompletionModel", "DepthCompletionNet"),
])
def test_an_old_name_warns_and_is_the_new_object(module, old, new):
    module = importlib.import_module(module)
    with pytest.warns(DeprecationWarning, match=f"{old} is deprecated; use .*{new}"):
        assert getattr(module, old) is getattr(module, new)


@pytest.mark.parametrize("old, new", [("dmzoo.data.sampling", "dmzoo.data.emulation"),
                                      ("dmzoo.data.holes", "dmzoo.data.emulation.holes")])
def test_an_old_module_warns_and_reexports_the_new_one(old, new):
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=f"{old} is deprecated"):
        shim = importlib.import_module(old)
    target = importlib.import_module(new)
    assert shim.__all__ == target.__all__
    assert all(getattr(shim, name) is getattr(target, name) for name in target.__all__)


@pytest.mark.parametrize("old, new", [
    ("dmzoo.data.base.DepthDataModule", "dmzoo.data.datamodule.DepthDataModule"),
    ("dmzoo.data.base.SubsetSource", "dmzoo.data.sources.SubsetSource"),
    ("dmzoo.data.base.rgb_to_tensor", "dmzoo.data.dataset.rgb_to_tensor"),
    ("dmzoo.data.layouts.base.SubsetSource", "dmzoo.data.layouts.base.CaptureSubset"),
    ("dmzoo.demo.OneCycleSchedule", "dmzoo.callbacks.OneCycleSchedule"),
    ("dmzoo.callbacks.colourise", "dmzoo.colour.colourise"),
    ("dmzoo.checkpoint_io.write_atomically", "dmzoo.atomic.write_atomically"),
])
def test_a_moved_name_warns_and_is_the_object_at_its_new_path(old, new):
    (old_module, old_name), (new_module, new_name) = (path.rsplit(".", 1) for path in (old, new))
    with pytest.warns(DeprecationWarning, match=f"^{old} is deprecated; use {new}$"):
        assert getattr(importlib.import_module(old_module), old_name) is \
            getattr(importlib.import_module(new_module), new_name)


def test_every_name_of_the_split_data_base_module_still_resolves():
    base = importlib.import_module("dmzoo.data.base")
    with pytest.warns(DeprecationWarning):
        resolved = {name: getattr(base, name) for name in dir(base)}
    assert len(resolved) == 24 and {"DepthDataModule", "PairedFileSource", "collate_batch"} <= set(resolved)
    assert all(resolved[name] is getattr(importlib.import_module(module), name) for name, module in base._MOVES.items())
    with pytest.raises(AttributeError, match="module 'dmzoo.data.base' has no attribute 'nope'"):
        base.nope  # noqa: B018


def test_a_saved_config_naming_an_old_class_path_still_loads(tmp_path):
    """A config a past run saved (e.g. ``dmzoo fit --config demo`` before OneCycleSchedule moved)."""
    import yaml

    from dmzoo.callbacks import OneCycleSchedule
    from dmzoo.recipes import config_path
    from dmzoo.reproduce import run

    config = yaml.safe_load(config_path("sample").read_text())
    config["trainer"]["callbacks"].append({"class_path": "dmzoo.demo.OneCycleSchedule",
                                           "init_args": {"max_lr": 0.002}})
    saved = tmp_path / "config.yaml"
    saved.write_text(yaml.safe_dump(config))
    with pytest.warns(DeprecationWarning, match="dmzoo.demo.OneCycleSchedule is deprecated; use "
                                                "dmzoo.callbacks.OneCycleSchedule"):
        cli = run(saved, {"trainer.default_root_dir": str(tmp_path)}, fit=False)
    (schedule,) = [c for c in cli.trainer.callbacks if isinstance(c, OneCycleSchedule)]
    assert schedule.max_lr == 0.002
    assert schedule.state_key == "OneCycleSchedule"  # the key its state has in the run's checkpoints


def test_every_submodule_is_an_attribute_of_dmzoo():
    names = {path.stem for path in SRC.glob("*.py")} - {"__init__"}
    names |= {path.parent.name for path in SRC.glob("*/__init__.py")}
    assert {"runtimes", "stream", "viewer", "demo", "colour"} <= names
    assert names <= set(dir(dmzoo))
    for name in sorted(names):  # what `import dmzoo; dmzoo.<name>` resolves, imported or not
        assert dmzoo.__getattr__(name) is importlib.import_module(f"dmzoo.{name}"), name


def test_one_datamodule_registry_names_every_dataset():
    assert list_datamodules() == ["folder", "kitti", "matterport", "nyuv2", "nyuv2_raw", "sample", "scannet"]
    assert datamodule_class_paths()["sample"] == "dmzoo.data.sample.MotorcycleDataModule"
    assert all(get_datamodule(name).cli_name == name for name in list_datamodules())
    with pytest.raises(ValueError, match="unknown DataModule 'nope'; valid choices: folder, kitti"):
        get_datamodule("nope")


class FlatSource(FrameSource):
    """Two grey 8 x 8 frames at 2 m."""

    has_sensor = False

    def __len__(self):
        return 2

    def name(self, index):
        return f"flat/{index}"

    def load(self, index):
        return RawSample(self.name(index), np.full((8, 8, 3), 128, np.uint8), None,
                         np.full((8, 8), 2.0, np.float32), key=self.name(index))


def test_a_dataset_is_one_registered_class_with_a_frame_source():
    @register_datamodule("flat-test")
    class FlatDataModule(DepthDataModule):
        needs_root = False

        def discover(self, split):
            return Discovery(FlatSource())

    try:
        data = get_datamodule("flat-test")(None, input_mode="emulate_from_gt", emulator="uniform",
                                           emulator_kwargs={"num_points": 5}, batch_size=2)
        batch = next(iter(data.val_dataloader()))
        assert batch["rgb"].shape == (2, 3, 8, 8) and batch["name"] == ["flat/0", "flat/1"]
        assert int((batch["depth"] > 0).sum()) == 10 and bool((batch["gt"] == 2.0).all())
    finally:
        from dmzoo.data import registry

        registry._DATAMODULES.pop("flat-test")


def test_register_emulator_makes_a_name_for_build_emulator():
    def keep_near(max_m: float = 1.0):
        return lambda rgb, depth, rng, key=None: np.where(depth <= max_m, depth, np.float32(0))

    register_emulator("keep_near_test", keep_near)
    try:
        assert "keep_near_test" in list_emulators()
        emulated = build_emulator("keep_near_test", max_m=1.5)(None, np.array([[1.0, 2.0]], np.float32), None)
        np.testing.assert_array_equal(emulated, [[1.0, 0.0]])
        with pytest.raises(ValueError, match="already registered"):
            register_emulator("keep_near_test", keep_near)
    finally:
        from dmzoo.data.emulation import registry

        registry._BUILDERS.pop("keep_near_test")


def test_models_import_nothing_from_losses():
    for path in (SRC / "models").glob("*.py"):
        assert "dmzoo.losses" not in path.read_text(), path.name


def test_datamodule_hyperparameters_are_plain_values(sample_datamodule):
    from dmzoo.data.emulation import IdentityEmulator

    hparams = sample_datamodule(emulator=IdentityEmulator()).hparams
    assert "emulator" not in hparams and hparams["crop_size"] == (48, 64)
    assert hparams["augment"]["hflip_p"] == 0.5 and hparams["augment"]["color_p"] == 0.0
