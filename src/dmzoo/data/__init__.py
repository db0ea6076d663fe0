"""Data: the embedded sample, dataset DataModules and sensor emulation.

Batches are dicts with keys ``rgb`` (B,3,H,W float in [0, 1]), ``depth`` (B,1,H,W sensor depth in
metres, 0 = missing), ``gt`` (B,1,H,W ground truth in metres, 0 = invalid) and ``name`` (list of
sample ids).
"""
from dmzoo.data import holes, sampling
from dmzoo.data.base import DepthDataModule
from dmzoo.data.folder import RGBDFolderDataModule
from dmzoo.data.kitti import KittiDepthCompletionDataModule
from dmzoo.data.matterport import MatterportDataModule
from dmzoo.data.nyuv2 import NYUv2DataModule
from dmzoo.data.registration import register_depth
from dmzoo.data.sample import MotorcycleDataModule, load_motorcycle
from dmzoo.data.sampling import build_emulator, list_emulators, seeded_rng
from dmzoo.data.scannet import ScanNetDataModule

__all__ = ["DepthDataModule", "KittiDepthCompletionDataModule", "MatterportDataModule",
           "MotorcycleDataModule", "NYUv2DataModule", "RGBDFolderDataModule", "ScanNetDataModule",
           "build_emulator", "holes", "list_emulators", "load_motorcycle", "register_depth", "sampling",
           "seeded_rng"]
