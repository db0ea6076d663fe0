"""Protocol cards: what each setting of a resolved config reads as, the one-line protocol, the doc."""
import importlib.util
import re
from pathlib import Path

import pytest

from dmzoo.distributed import BatchSplitError
from dmzoo.protocol import format_card, protocol_card, protocol_line
from dmzoo.reproduce import resolve_config

ROOT = Path(__file__).resolve().parents[1]


def values(config) -> dict[str, str]:
    return {setting.name: setting.value for setting in protocol_card(config)}


def test_the_matterport_card_reads_the_authors_settings_from_the_config():
    card = {s.name: s for s in protocol_card(resolve_config("matterport_dm_lrn_b4"))}
    assert card["batch"].value == "global 32, split at launch over the devices found (trainer.devices: auto) x 1 node, at most 32 per device"
    assert card["batch"].short == "batch 32" and card["batch"].source.startswith("authors' configs")
    assert card["batch-norm statistics"].value == ("synchronised (trainer.sync_batchnorm: true): each forward's images "
                                                   "of every process together")
    assert card["loss reduction"].value == "mean over every valid pixel of the batch"
    assert card["batch norm"].short == "network in eval mode after the first epoch (authors)"
    assert card["augmentation"].value == "none" and card["scale"].short == "median alignment"
    assert card["ImageNet start"].short == "authors' ImageNet start"
    assert card["checkpoint"].value == "last epoch; best on validation (val/rmse) printed beside"
    assert card["loss"].key == "model.init_args.loss"


def test_overrides_and_class_defaults_change_the_card():
    config = resolve_config("matterport_dm_lrn_b4", {
        "data.init_args.batch_size": 8, "trainer.accumulate_grad_batches": 4, "model.init_args.pretrained": False,
        "trainer.devices": 1,
        "trainer.callbacks": [{"class_path": "dmzoo.callbacks.BatchNormSchedule",
                               "init_args": {"finetune_epochs": 2, "mode": "paper"}}],
        "model.init_args.loss_reduction": "image", "model.init_args.align_median": False,
        "model.init_args.model_kwargs": {"build": "timm"}})
    config["data"]["init_args"].pop("augment")  # the DataModule's own default: none for Matterport3D
    read = values(config)
    assert read["batch"] == "global 32 = 8 per device x 1 device x 1 node x 4 accumulated"
    assert read["batch-norm statistics"] == "one process: each forward's 8 images (trainer.sync_batchnorm: true, for several)"
    assert read["ImageNet start"] == "none: random initialisation"
    assert read["batch norm"].startswith("trains in the first 2 epochs; then statistics and affine weights fixed")
    assert read["loss reduction"] == "mean over the images of the batch"
    assert read["scale"] == "as predicted (no alignment)" and read["augmentation"] == "none"
    config["model"]["init_args"]["pretrained"] = True
    assert values(config)["ImageNet start"].startswith("ImageNet: timm's weights")
    assert values(resolve_config("kitti_log_l2"))["augmentation"] == "horizontal flip p=0.5"



def test_the_card_splits_the_global_batch_over_devices_and_nodes():
    def read(**overrides):
        return values(resolve_config("matterport_dm_lrn_b4", overrides))

    four = read(**{"trainer.devices": 4})
    assert four["batch"] == "global 32 = 8 per device x 4 devices x 1 node"
    assert four["batch-norm statistics"] == ("synchronised (trainer.sync_batchnorm: true): each forward's 32 images "
                                             "over the 4 processes")
    nodes = read(**{"trainer.devices": "2", "trainer.num_nodes": 2, "global_batch.max_per_device": 4})
    assert nodes["batch"] == "global 32 = 4 per device x 2 devices x 2 nodes x 2 accumulated"
    assert nodes["batch-norm statistics"].endswith("each forward's 16 images over the 4 processes")
    unsynced = read(**{"trainer.devices": [0, 1], "trainer.sync_batchnorm": False})
    assert unsynced["batch-norm statistics"] == "per device (trainer.sync_batchnorm: false): each device's own 16 images"
    with pytest.raises(BatchSplitError, match="global batch 32 .* over 3 devices x 1 node = 3 processes"):
        read(**{"trainer.devices": 3})


def test_the_promptda_card_reads_the_authors_adamw_and_batch():
    read = values(resolve_config("folder_finetune_promptda"))
    assert read["optimizer"] == "AdamW, lr 5e-06, betas (0.9, 0.999), weight decay 0.01"
    assert read["batch"] == ("global 16, split at launch over the devices found (trainer.devices: auto) x 1 node, "
                             "at most 2 per device") and read["loss"] == "l1"
    on_gpus = values(resolve_config("folder_finetune_promptda", {"trainer.devices": 8}))
    assert on_gpus["batch"] == "global 16 = 2 per device x 8 devices x 1 node"  # the authors' 2 on each of 8 GPUs

def test_protocol_line_shares_common_settings_and_lists_the_rest_per_run():
    cards = {"DM-LRN": protocol_card(resolve_config("matterport_dm_lrn_b4")),
             "LRN": protocol_card(resolve_config("matterport_lrn_b4"))}
    line = protocol_line(cards)
    first, second = line.splitlines()
    assert first.startswith("protocol: Matterport3D 256x320, batch 32, Adam 0.0001, constant lr, 100 epochs, authors' ImageNet "
                            "start, network in eval mode after the first epoch (authors), batch norm of the global "
                            "batch, no augmentation")
    assert "dm_lrn_b4" not in first and second == "per run, model: DM-LRN: dm_lrn_b4; LRN: lrn_b4"
    table = format_card(cards)
    assert "| model | DM-LRN: dm_lrn_b4; LRN: lrn_b4 |" in table and "| batch | global 32, split at launch over the devices found (trainer.devices: auto) x 1 node, at most 32 per device |" in table


def test_docs_reproducing_holds_the_current_card_of_every_recipe(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "scripts"))  # the script imports its neighbour generated_block
    spec = importlib.util.spec_from_file_location("reproducing_doc", ROOT / "scripts" / "reproducing_doc.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    doc = (ROOT / "docs" / "reproducing.md").read_text()
    block = re.search(re.escape(script.START) + r"\n(.*)\n" + re.escape(script.END), doc, flags=re.S)
    assert block is not None and block[1] == script.cards(), "run `make reproducing-doc`"


def test_an_official_comparison_run_names_the_official_code_and_its_choices():
    official = {s.name: s for s in protocol_card(resolve_config("matterport_msg_chn"))}
    ours = {s.name: s for s in protocol_card(resolve_config("matterport_msg_chn_ours"))}
    assert official["optimizer"].value == "Adam, lr 0.001, betas (0.9, 0.999), weight decay 0.0002"
    assert official["optimizer"].source.startswith("anglixjtu/msg_chn_wacv20 @ 6910894")
    assert official["lr schedule"].value.startswith("MultiStepLR {'milestones': [4, 9, 14,")
    assert official["loss reduction"].value == "the official loss's own"
    assert official["output"].short == "clamp [0.001 m, no cap]"
    assert official["output"].source.startswith("dmzoo's choice: the paper does not say how the KITTI crop")
    assert ours["loss"].value == "pairwise_log_l1" and ours["batch"].value == "global 32, split at launch over the devices found (trainer.devices: auto) x 1 node, at most 32 per device"
    assert ours["optimizer"].source == "paper, Experimental setup, Implementation details"
    assert ours["lr schedule"].value == "constant"
    dm_lrn = {s.name: s for s in protocol_card(resolve_config("matterport_dm_lrn_b4"))}
    assert dm_lrn["output"].value == "log depth, the network's own output"
    gansbeke = {s.name: s for s in protocol_card(resolve_config(
        "matterport_van_gansbeke2019", {"model.init_args.pretrained": "erfnet_pretrained.pth"}))}
    assert gansbeke["ImageNet start"].value == "Cityscapes ERFNet weights in the global branch from erfnet_pretrained.pth"
    assert gansbeke["ImageNet start"].source.startswith("dmzoo's choice: the official KITTI training starts")
