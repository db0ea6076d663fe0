"""Data: the embedded sample, dataset DataModules and sensor emulation.

Batches are dicts with keys ``rgb`` (B,3,H,W float in [0, 1]), ``depth`` (B,1,H,W sensor depth in
metres, 0 = missing), ``gt`` (B,1,H,W ground truth in metres, 0 = invalid) and ``name`` (list of
sample ids).
"""
from dmzoo.data import emulation
from dmzoo.data.datamodule import DepthDataModule
from dmzoo.data.folder import RGBDFolderDataModule
from dmzoo.data.kitti import KittiDepthCompletionDataModule
from dmzoo.data.matterport import MatterportDataModule
from dmzoo.data.nyuv2 import NYUv2DataModule
from dmzoo.data.nyuv2_raw import NYUv2RawDataModule, read_raw_pair
from dmzoo.data.registration import register_depth
from dmzoo.data.sample import MotorcycleDataModule, load_motorcycle
from dmzoo.data.emulation import build_emulator, holes, list_emulators, register_emulator, seeded_rng
from dmzoo.data.scannet import ScanNetDataModule

__all__ = ["DepthDataModule", "KittiDepthCompletionDataModule", "MatterportDataModule",
           "MotorcycleDataModule", "NYUv2DataModule", "NYUv2RawDataModule", "RGBDFolderDataModule",
           "ScanNetDataModule", "build_emulator", "emulation", "holes", "list_emulators", "load_motorcycle",
           "read_raw_pair", "register_depth", "register_emulator", "seeded_rng"]


def __getattr__(name: str):
    if name == "sampling":  # the deprecated module, imported (and warning) on first use
        import importlib

        return importlib.import_module("dmzoo.data.sampling")
    raise AttributeError(f"module 'dmzoo.data' has no attribute {name!r}")
