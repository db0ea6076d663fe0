"""Fuzz target: the ``folder`` layout (``rgb/`` + ``depth/``) whose depth map is the input, read on both grids."""
from pathlib import Path

from runner import Target, main

from dmzoo.data.layouts.folder import FolderSource


def parse(path: Path) -> None:
    root = path.parent.parent
    colour = root / "rgb" / f"{path.stem}.png"
    if not colour.is_file():  # written once per process: the input's partner, 12 x 16
        from fixtures.captures import flat_rgb, write_png

        write_png(colour, flat_rgb(1, (12, 16)))
    for grid in ("depth", "rgb"):
        source = FolderSource(root, intrinsics=(20.0, 20.0, 7.5, 5.5), grid=grid)
        for index in range(len(source)):
            source.read(index)


def seeds(folder: Path) -> list[Path]:
    import numpy as np
    from fixtures.captures import depth_metres, write_png

    sizes = {"same.png": (12, 16), "finer.png": (24, 32), "coarser.png": (6, 8), "other_aspect.png": (12, 12)}
    for name, size in sizes.items():
        write_png(folder / name, np.rint(depth_metres(0, size) * 1000).astype(np.uint16))
    return [folder / name for name in sizes]


TARGET = Target("folder", "depth/frame.png", parse, seeds)

if __name__ == "__main__":
    main(TARGET)
