"""The authors' 13 trained Matterport3D checkpoints, as timm-style pretrained tags.

``create_model("dm_lrn_b4.mp3d", pretrained=True)`` downloads the authors' release file into
the torch hub cache and converts it; ``checkpoint_path=`` loads a file you already have.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

RELEASE_URL = "https://github.com/saic-vul/saic_depth_completion/releases/download/v1.0/"


@dataclass(frozen=True)
class PretrainedTag:
    """One released checkpoint: its file, what it was trained on and with which loss."""

    model: str
    tag: str
    file: str
    loss: str
    trained_on: str = "Matterport3D (Huang et al.'s split), 256x320"

    @property
    def name(self) -> str:
        return f"{self.model}.{self.tag}"

    @property
    def url(self) -> str:
        return RELEASE_URL + self.file


_LOG_L1 = "log L1 (mean |log gt - log prediction|)"
PRETRAINED: dict[str, PretrainedTag] = {t.name: t for t in [
    *(PretrainedTag(f"lrn_b{b}", "mp3d", f"lrn_b{b}.pth", _LOG_L1) for b in range(5)),
    PretrainedTag("lrn_b4", "mp3d_berhu", "lrn_b4_berhu.pth", "BerHu"),
    PretrainedTag("lrn_mask_b4", "mp3d", "lrn_b4_mask.pth", _LOG_L1),
    *(PretrainedTag(f"dm_lrn_b{b}", "mp3d", f"dm-lrn_b{b}.pth", _LOG_L1) for b in range(5)),
    PretrainedTag("dm_lrn_b4", "mp3d_berhu", "dm-lrn_b4_berhu.pth", "BerHu"),
]}


def download_pretrained(tag: PretrainedTag) -> Path:
    """The cached release file of ``tag``, downloaded into ``<torch hub>/checkpoints`` if missing."""
    target = Path(torch.hub.get_dir()) / "checkpoints" / f"dmzoo_{tag.file}"
    if target.is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        torch.hub.download_url_to_file(tag.url, str(target), progress=False)
    except Exception as error:  # urllib raises several unrelated types when offline
        raise RuntimeError(
            f"could not download the authors' {tag.name} weights from {tag.url} "
            f"({type(error).__name__}: {error}). Download that file by other means and pass it: "
            f"dmzoo.create_model({tag.model!r}, checkpoint_path='{tag.file}')") from error
    return target
