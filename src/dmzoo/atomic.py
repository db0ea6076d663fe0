"""Atomic file writes: a reader sees the old file or the complete new one, never a partial one.

Every file dmzoo writes for later reading goes through here: checkpoints, predictions, exported
models, the runtimes' export cache, downloads and the data caches (segmentations, NYUv2 raw
frames). :func:`atomic_paths` gives each destination a temporary path of its own beside it (a
unique name, so two processes writing one file never share a temporary), for writers that take a path (``onnx.save``, ONNX Runtime's optimised-model path,
``openvino.save_model``, a download); once the block ends cleanly each temporary is fsynced and
renamed onto its destination, and on any exception every temporary is removed.
:func:`write_atomically` is the same for a writer that takes an open binary handle.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_paths", "write_atomically"]

#: Permissions of a written file (``mkstemp`` creates its files readable by the owner only).
FILE_MODE = 0o644


def _fsync(path: str | os.PathLike, flags: int = os.O_RDONLY) -> None:
    descriptor = os.open(path, flags)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


@contextlib.contextmanager
def atomic_paths(*destinations: str | os.PathLike) -> Iterator[tuple[Path, ...]]:
    """Temporary paths beside ``destinations``, renamed onto them once the ``with`` block succeeds.

    Each temporary is ``.<stem>.<unique>.partial<suffix>`` in its destination's folder (the same
    file system, so the rename is atomic; the suffix kept, for writers that read it). Temporaries
    of one call share their unique part, so files that name each other by stem (OpenVINO's
    ``.xml`` and ``.bin``) keep doing so. They are renamed in the order given: name last the
    file whose presence says the set is complete. On any exception in the block (or while
    committing) every temporary is removed and the destinations are left as they were.
    """
    destinations_ = [Path(path) for path in destinations]
    if not destinations_:
        raise ValueError("atomic_paths needs at least one destination path")
    first = destinations_[0]
    descriptor, name = tempfile.mkstemp(prefix=f".{first.stem}.", suffix=f".partial{first.suffix}", dir=first.parent)
    os.close(descriptor)
    unique = Path(name).name[len(f".{first.stem}."):-len(f".partial{first.suffix}")]
    temporaries = [Path(name)]
    try:
        for path in destinations_[1:]:
            temporary = path.with_name(f".{path.stem}.{unique}.partial{path.suffix}")
            os.close(os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, FILE_MODE))
            temporaries.append(temporary)
        yield tuple(temporaries)
        for path in destinations_:
            _fsync(temporaries[0])
            os.chmod(temporaries[0], FILE_MODE)
            os.replace(temporaries[0], path)
            del temporaries[0]
    except BaseException:
        for temporary in temporaries:  # those not renamed yet
            temporary.unlink(missing_ok=True)
        raise
    for folder in {path.parent for path in destinations_}:
        with contextlib.suppress(OSError):  # make the renames durable; not every file system allows it
            _fsync(folder)


def write_atomically(path: str | os.PathLike, write: Callable[[IO[bytes]], Any]) -> Path:
    """Call ``write(handle)`` on a temporary file beside ``path`` (:func:`atomic_paths`), then rename it to ``path``.

    ``path`` is either the old file or the complete new one, never a truncated one. On any error
    the temporary file is removed and ``path`` is left as it was.
    """
    with atomic_paths(path) as (temporary,):
        with open(temporary, "wb") as handle:
            write(handle)
    return Path(path)
