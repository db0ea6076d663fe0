"""Released weights: the authors' 13 trained checkpoints, the ImageNet start of their encoder, and
the comparison models' checkpoints on Google Drive.

``create_model("dm_lrn_b4.mp3d", pretrained=True)`` downloads the authors' release file once into
the torch hub cache, checked before it is cached, and converts it; ``checkpoint_path=`` loads a
file you already have. ``create_model("dm_lrn_b4", pretrained=True)`` starts the encoder from the
EfficientNet-PyTorch ImageNet file the authors' code loaded (:data:`IMAGENET_FILES`).
``create_model("msg_chn.kitti", pretrained=True)`` fetches a release that its authors put on
Google Drive (:data:`DRIVE_TAGS`) through gdown (``pip install 'dmzoo[drive]'``), with the same
checks. Every tag states the licence of its weights (``licence``).
"""
from __future__ import annotations

import fnmatch
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import torch

from dmzoo.atomic import atomic_paths
from dmzoo.checkpoint_io import CheckpointError

RELEASE_URL = "https://github.com/saic-vul/saic_depth_completion/releases/download/v1.0/"
#: EfficientNet-PyTorch's 1.0 release, the ImageNet weights the authors' encoder starts from.
IMAGENET_RELEASE_URL = "https://github.com/lukemelas/EfficientNet-PyTorch/releases/download/1.0/"
#: Backbone (B-number) -> its file there; the digits after the last ``-`` begin its sha256.
IMAGENET_FILES = {0: "efficientnet-b0-355c32eb.pth", 1: "efficientnet-b1-f1951068.pth",
                  2: "efficientnet-b2-8bb594d6.pth", 3: "efficientnet-b3-5fb5a3c3.pth",
                  4: "efficientnet-b4-6ed6700e.pth"}


class DownloadError(RuntimeError):
    """Trained weights that could not be fetched (offline, refused, or not what was asked for); the
    message names the source (a URL or a hub id) and how to pass a file fetched by other means."""


@dataclass(frozen=True)
class PretrainedTag:
    """One released checkpoint: its file, what it was trained on and with which loss."""

    model: str
    tag: str
    file: str
    loss: str
    trained_on: str = "Matterport3D (Huang et al.'s split), 256x320"
    #: saic-vul/saic_depth_completion, whose release these files are, is MPL-2.0 (its LICENSE and README).
    licence: str = "MPL-2.0"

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


def hub_download(url: str, file: str, what: str, fix: str, check_hash: bool = False,
                 verify: Callable[[Path], object] | None = None, expected: str | None = None) -> Path:
    """``<torch hub>/checkpoints/<file>``, downloaded from ``url`` (with a progress bar) if it is not there yet.

    See :func:`checked_download` for the temporary file and the checks.

    Args:
        what: the weights, for the error message (``"the dm_lrn_b4.mp3d weights"``).
        fix: how to pass a file fetched by other means, for the error message.
        check_hash: require the download's sha256 to begin with the hex digits after the last
            ``-`` of ``file`` (torch.hub's ``check_hash`` convention).
        verify: ``verify(path)`` raises for a file that is not what was asked for (e.g. not a
            checkpoint of the tag's model).
        expected: what a verified file is, for the error message (default: ``what``).
    """
    hash_prefix = torch.hub.HASH_REGEX.search(file).group(1) if check_hash else None
    return checked_download(
        Path(torch.hub.get_dir()) / "checkpoints" / file, url,
        lambda temporary: torch.hub.download_url_to_file(url, str(temporary), hash_prefix=hash_prefix, progress=True),
        what, fix, verify, expected)


def checked_download(target: Path, source: str, fetch: Callable[[Path], object], what: str, fix: str,
                     verify: Callable[[Path], object] | None = None, expected: str | None = None) -> Path:
    """``target``, written by ``fetch(temporary)`` and checked by ``verify(temporary)`` if it is not there yet.

    The download goes to a temporary file of its own beside ``target``
    (:func:`~dmzoo.atomic.atomic_paths`) and is renamed onto it only once it passed its checks,
    so a partial or wrong download is never cached, and two processes downloading one file do
    not write into each other's. ``source`` (a URL) and ``fix`` (how to pass a file fetched by
    other means) go into the error messages.
    """
    if target.is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    local_way = f"Download that file by other means and pass it: {fix}, or put it at {target}"
    with atomic_paths(target) as (temporary,):
        try:
            fetch(temporary)
        except Exception as error:  # urllib and gdown raise several unrelated types when offline
            raise DownloadError(f"could not download {what} from {source} ({type(error).__name__}: {error}). "
                               f"{local_way}") from error
        if verify is not None:
            try:
                verify(temporary)
            except (CheckpointError, ValueError, OSError) as error:
                raise DownloadError(f"the file downloaded from {source} is not {expected or what}, so it was not "
                                   f"cached ({error}). {local_way}") from error
    return target


def cached_file(tag: PretrainedTag) -> Path:
    """Where ``tag``'s release file is cached: ``<torch hub>/checkpoints/dmzoo_<release file>``."""
    return Path(torch.hub.get_dir()) / "checkpoints" / f"dmzoo_{tag.file}"


def download_pretrained(tag: PretrainedTag, verify: Callable[[Path], object] | None = None) -> Path:
    """The cached release file of ``tag`` (:func:`cached_file`), downloaded once if missing.

    ``verify(path)`` raises for a download that is not a checkpoint of the tag's model, which is
    then never cached (see :func:`hub_download`).
    """
    return hub_download(tag.url, cached_file(tag).name, f"the {tag.name} weights",
                        f"dmzoo.create_model({tag.model!r}, checkpoint_path='{tag.file}')", verify=verify,
                        expected=f"a usable {tag.model} checkpoint")


def download_imagenet_start(backbone: int) -> Path:
    """The cached EfficientNet-PyTorch ImageNet file of EfficientNet-B``backbone``, checked by hash.

    It is cached under its release name, where EfficientNet-PyTorch itself caches it.
    """
    file = IMAGENET_FILES[backbone]
    return hub_download(IMAGENET_RELEASE_URL + file, file,
                        f"the ImageNet weights of EfficientNet-B{backbone} (EfficientNet-PyTorch's "
                        "release, the authors' start)",
                        f"dmzoo.create_model(..., pretrained='{file}')", check_hash=True)


@dataclass(frozen=True)
class DriveTag:
    """One checkpoint released on Google Drive by its authors: ``<model>.<tag>``.

    ``file_id`` is the Drive id of the file itself. Where the release links only a Drive folder,
    ``folder_id`` is that folder's id and ``file`` a shell-style pattern of the file's name in it:
    the folder is listed when downloading, and exactly one file must match. ``published`` is the
    page that gives the link.
    """

    model: str
    tag: str
    file: str
    licence: str
    trained_on: str
    published: str
    file_id: str = ""
    folder_id: str = ""

    def __post_init__(self) -> None:
        if bool(self.file_id) == bool(self.folder_id):
            raise ValueError(f"Drive tag {self.name!r} needs exactly one of file_id and folder_id")

    @property
    def name(self) -> str:
        return f"{self.model}.{self.tag}"

    @property
    def url(self) -> str:
        if self.file_id:
            return f"https://drive.google.com/file/d/{self.file_id}"
        return f"https://drive.google.com/drive/folders/{self.folder_id}"


#: ``<model>.<tag>`` -> its Google-Drive release. The file names of the two folder releases were
#: read from the official training code (what it saves) and the projects' issues, not from a
#: listing of the folder.
DRIVE_TAGS: dict[str, DriveTag] = {t.name: t for t in [
    # The file's name and its {"net": state_dict, "optimizer": ..., "epoch": ...} content as
    # Liu et al.'s Monitored Distillation code downloads and loads it (the README links the file).
    DriveTag("msg_chn", "kitti", "final.pth.tar", "unstated (the repository's code is Apache-2.0)",
             "KITTI depth completion (train split, 1216x352 crops, 28 epochs)",
             "https://github.com/anglixjtu/msg_chn_wacv20#results", file_id="15u4MP3y4MtTk2ile-bwX8Ff2qdufCgxf"),
    # main.py copies the best epoch to model_best_epoch_<N>.pth.tar: {"state_dict": ..., "epoch": ...,
    # "optimizer": ..., "loss": ...}, keys with "module." when trained with --multi (DataParallel).
    DriveTag("van_gansbeke2019", "kitti", "model_best_epoch*.pth.tar", "CC BY-NC 4.0 (non-commercial)",
             "KITTI depth completion (train split; global branch started from Cityscapes ERFNet)",
             "https://github.com/wvangansbeke/Sparse-Depth-Completion#trained-models",
             folder_id="1U7dvH4sC85KRVuV19fRpaMzJjE-m3D9x"),
    # The agents save epoch_<N>.pt: {"epoch", "config", "model_state_dict": [model, boundary UNet], ...}.
    DriveTag("huang2019", "mp3d", "*.pt", "unstated (the repository's code is MIT)",
             "Matterport3D (Huang et al.'s split)",
             "https://github.com/patrickwu2/Depth-Completion/blob/master/doc/train_test.md",
             folder_id="1gmQS2mkIs9KO4m-eTI1zfTnXiqNQYbTp"),
]}


def drive_cached_file(tag: DriveTag) -> Path:
    """Where ``tag``'s file is cached: ``<torch hub>/checkpoints/dmzoo_<model>.<tag>.pth``."""
    return Path(torch.hub.get_dir()) / "checkpoints" / f"dmzoo_{tag.name}.pth"


def require_gdown() -> ModuleType:
    """The gdown module, or ``ImportError`` naming the extra that installs it."""
    try:
        import gdown
    except ImportError as error:
        raise ImportError("downloading weights from Google Drive needs gdown: pip install 'dmzoo[drive]' "
                          "(or download the file by other means and pass checkpoint_path=)") from error
    return gdown


def _folder_file_id(gdown: ModuleType, tag: DriveTag) -> str:
    """The Drive id of the one file in ``tag``'s folder whose name matches ``tag.file``."""
    listing = gdown.download_folder(id=tag.folder_id, skip_download=True, quiet=True) or []
    found = [entry for entry in listing if fnmatch.fnmatch(Path(entry.path).name, tag.file)]
    if len(found) != 1:
        names = ", ".join(entry.path for entry in listing) or "nothing"
        raise LookupError(f"{len(found)} files of the Drive folder match {tag.file!r} (it holds {names})")
    return found[0].id


def download_drive(tag: DriveTag, verify: Callable[[Path], object] | None = None) -> Path:
    """The cached file of ``tag`` (:func:`drive_cached_file`), downloaded once with gdown if missing.

    gdown shows a progress bar. ``verify(path)`` raises for a download that is not a checkpoint of
    the tag's model (e.g. Drive's page in place of the file), which is then never cached.
    """
    target = drive_cached_file(tag)
    if target.is_file():
        return target
    gdown = require_gdown()

    def fetch(temporary: Path) -> None:
        file_id = tag.file_id or _folder_file_id(gdown, tag)
        if gdown.download(id=file_id, output=str(temporary), quiet=False) is None:
            raise OSError("gdown got no file (Drive refused the download)")

    return checked_download(target, tag.url, fetch, f"the {tag.name} weights ({tag.file})",
                            f"dmzoo.create_model({tag.model!r}, checkpoint_path=<the file {tag.file} of {tag.url}>)",
                            verify, f"a usable {tag.model} checkpoint")


def release_hint(model: str) -> str:
    """Which released files hold ``model``'s weights, for an error about a file that is not one of them."""
    tags = [t for t in [*PRETRAINED.values(), *DRIVE_TAGS.values()] if t.model == model]
    if not tags:
        return ""
    files = "; ".join(f"{t.file} (tag {t.name}: {t.url})" for t in tags)
    return (f"The {model} weights its authors released: {files}; create_model('{tags[0].name}', "
            "pretrained=True) downloads and checks them, and checkpoint_path= takes that file.")
