"""Fuzz target: a RealSense SDK ``.bag`` (``realsense``): the ROS 1 bag's records, index and chunks,
the streams' calibration, the pairing and the first frames on both grids."""
from pathlib import Path

from runner import Target, main

from dmzoo.data.layouts.realsense import RealSenseSource


def parse(path: Path) -> None:
    for grid in ("rgb", "depth"):
        source = RealSenseSource(path, grid=grid, max_time_difference=1.0)
        for index in range(min(len(source), 2)):
            source.read(index)


def seeds(folder: Path) -> list[Path]:
    import numpy as np

    from fixtures.recordings import write_realsense_bag, write_realsense_capture, yuyv_test_image

    small = {"depth_size": (12, 16), "color_size": (9, 12)}
    write_realsense_capture(folder / "plain.bag", frames=2, **small)
    write_realsense_capture(folder / "lz4.bag", frames=2, compression="lz4", file_version=4,
                            frame_depth_units=[0.00025, 0.0005], **small)
    write_realsense_capture(folder / "bz2.bag", frames=1, compression="bz2", file_version=2, **small)
    write_realsense_bag(folder / "yuyv.bag", [np.full((12, 16), 1500, np.uint16)], [yuyv_test_image((12, 16))],
                        color_encoding="yuyv")
    return sorted(folder.glob("*.bag"))


TARGET = Target("realsense_bag", "recording.bag", parse, seeds)

if __name__ == "__main__":
    main(TARGET)
