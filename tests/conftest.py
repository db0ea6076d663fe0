"""Shared fixtures: tiny RGB-D tensors, the embedded sample at tiny size, the authors' reference
data and checkpoints built from it; and the ``slow`` marker (``pytest -m "not slow"`` skips them).

Writers of on-disk datasets and captures are in the ``fixtures`` package next to this file.
"""
import os
import zlib
from pathlib import Path

import pytest
import torch

if os.environ.get("PYTEST_XDIST_WORKER"):  # `make test` runs one worker per core: one thread each
    torch.set_num_threads(1)
# `auto` would export each test's fresh checkpoint (30 s apiece); test_runtimes.py asks for each runtime.
os.environ.setdefault("DMZOO_RUNTIME", "torch")

from dmzoo.precision import PRECISION_ENV  # noqa: E402

# `make test` first prints what this machine's default_precision() chooses. Then every test
# trains on the same path whatever the CPU: fp32 unless it asks for a precision through the
# `precision` fixture, so a CPU without bf16 runs the bf16 paths too, and one with it the fp32 paths.
os.environ.setdefault(PRECISION_ENV, "32-true")
#: The precisions that default_precision() or a shipped config can choose for a CPU run.
PRECISIONS = ("32-true", "bf16-mixed")


@pytest.fixture(params=PRECISIONS)
def precision(request, monkeypatch):
    """Each of :data:`PRECISIONS` in turn as ``default_precision()``'s choice (``$DMZOO_PRECISION``);
    a test narrows it with ``@pytest.mark.parametrize("precision", [...], indirect=True)``."""
    monkeypatch.setenv(PRECISION_ENV, request.param)
    return request.param


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: takes more than about 15 s (ONNX export, kill-and-resume, DDP); "
                                       'deselect with -m "not slow"')


def random_rgbd(n=2, h=64, w=80, seed=0, hole_fraction=0.3):
    """``(rgb, depth)``: n x 3 x h x w RGB in [0, 1], n x 1 x h x w depth 0.5-4.5 m with holes (0)."""
    generator = torch.Generator().manual_seed(seed)
    rgb = torch.rand(n, 3, h, w, generator=generator)
    depth = 0.5 + 4 * torch.rand(n, 1, h, w, generator=generator)
    depth[torch.rand(n, 1, h, w, generator=generator) < hole_fraction] = 0
    return rgb, depth


@pytest.fixture(scope="session")
def rgbd():
    """``fn(n=2, h=64, w=80, seed=0, hole_fraction=0.3) -> (rgb, depth)``: seeded network inputs."""
    return random_rgbd


@pytest.fixture
def sample_datamodule():
    """``fn(**overrides) -> MotorcycleDataModule``, tiny by default: 48 x 64 crops, batch 2, 4 crops
    per epoch, one evaluation view."""
    from dmzoo.data.sample import MotorcycleDataModule

    def build(**overrides):
        settings = {"crop_size": (48, 64), "batch_size": 2, "samples_per_epoch": 4, "eval_views": 1, **overrides}
        return MotorcycleDataModule(**settings)
    return build


#: Key lists, inputs and outputs of the authors' code for five models (see test_authors.py).
AUTHORS_REFERENCE = Path(__file__).parent / "data" / "authors_reference"
AUTHORS_MODELS = ("lrn_b0", "lrn_b4", "lrn_mask_b4", "dm_lrn_b0", "dm_lrn_b4")


def rule_value(key: str, shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
    """The reference's weight rule: values from a generator seeded with ``crc32(key)``.

    Running statistics get a variance in [0.75, 1.25) and a mean of 0.1 N(0, 1); vectors get
    ``base + 0.1 N(0, 1)`` (base 1 for a weight, 0 otherwise); kernels ``N(0, 1) / sqrt(fan_in)``;
    integer tensors 0.
    """
    if not dtype.is_floating_point:
        return torch.zeros(shape, dtype=dtype)
    g = torch.Generator().manual_seed(zlib.crc32(key.encode()))
    leaf = key.rsplit(".", 1)[-1]
    if leaf == "running_var":
        return 0.75 + 0.5 * torch.rand(shape, generator=g)
    if leaf == "running_mean":
        return 0.1 * torch.randn(shape, generator=g)
    if len(shape) <= 1:
        return (1.0 if leaf == "weight" else 0.0) + 0.1 * torch.randn(shape, generator=g)
    fan_in = 1
    for s in shape[1:]:
        fan_in *= s
    return torch.randn(shape, generator=g) / fan_in ** 0.5


def build_authors_state_dict(name: str) -> dict[str, torch.Tensor]:
    state = {}
    for line in (AUTHORS_REFERENCE / f"keys_{name}.txt").read_text().splitlines():
        key, shape, dtype = line.split("\t")
        dims = () if shape == "-" else tuple(int(s) for s in shape.split("x"))
        state[key] = rule_value(key, dims, getattr(torch, dtype))
    return state


@pytest.fixture(scope="session")
def authors_reference():
    """The folder of the authors' reference data."""
    return AUTHORS_REFERENCE


@pytest.fixture(scope="session")
def authors_state_dict():
    """``fn(name) -> state dict`` in the authors' naming, with the reference's weights."""
    return build_authors_state_dict


@pytest.fixture(scope="session")
def authors_inputs():
    """``{size: {"rgb", "depth"}}`` at 96x128 (two images), 240x328 and 256x320."""
    return torch.load(AUTHORS_REFERENCE / "inputs.pt")


@pytest.fixture(scope="session")
def authors_files(tmp_path_factory):
    """``<dmzoo name>.pth`` in the authors' format, as their ``Snapshoter`` writes it."""
    folder = tmp_path_factory.mktemp("authors")
    for name in AUTHORS_MODELS:
        torch.save({"model": build_authors_state_dict(name), "optimizer": {}, "scheduler": {}},
                   folder / f"{name}.pth")
    return folder


@pytest.fixture(scope="session")
def release_folder(authors_files, tmp_path_factory):
    """The same files under the names of the authors' release (``dm-lrn_b4.pth``, ...)."""
    from dmzoo.models import PRETRAINED

    folder = tmp_path_factory.mktemp("release")
    for tag in PRETRAINED.values():
        if tag.tag == "mp3d" and tag.model in AUTHORS_MODELS:
            (folder / tag.file).write_bytes((authors_files / f"{tag.model}.pth").read_bytes())
    return folder


@pytest.fixture(scope="session")
def dm_lrn_b0_release(tmp_path_factory):
    """The release file of ``dm_lrn_b0.mp3d`` (``dm-lrn_b0.pth``) in the authors' format, reference weights."""
    path = tmp_path_factory.mktemp("release_b0") / "dm-lrn_b0.pth"
    torch.save({"model": build_authors_state_dict("dm_lrn_b0"), "optimizer": {}, "scheduler": {}}, path)
    return path


@pytest.fixture
def planted_cache(monkeypatch, tmp_path, dm_lrn_b0_release):
    """A torch hub cache holding ``dm_lrn_b0.mp3d`` where dmzoo caches it; every download fails.

    Returns the release file planted (``<hub>/checkpoints/dmzoo_dm-lrn_b0.pth``).
    """
    cache = tmp_path / "hub" / "checkpoints"
    cache.mkdir(parents=True)
    planted = cache / "dmzoo_dm-lrn_b0.pth"
    planted.write_bytes(dm_lrn_b0_release.read_bytes())

    def offline(url, dst, **kwargs):
        raise OSError(f"no network in this test (asked for {url})")

    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    monkeypatch.setattr(torch.hub, "download_url_to_file", offline)
    return planted


@pytest.fixture(scope="session")
def random_b0_checkpoint(tmp_path_factory):
    """A DM-LRN B0 Lightning checkpoint of random weights (run on PyTorch: DMZOO_RUNTIME=torch above)."""
    from fixtures.checkpoints import write_checkpoint

    path = tmp_path_factory.mktemp("model") / "run.ckpt"
    write_checkpoint(path)
    return path
