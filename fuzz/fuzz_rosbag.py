"""Fuzz target: a ROS 1 ``.bag`` of depth and colour image topics (``rosbag``), its index and first frames."""
from pathlib import Path

from runner import Target, main

from dmzoo.data.layouts.rosbag import RosbagSource


def parse(path: Path) -> None:
    source = RosbagSource(path)
    for index in range(min(len(source), 2)):
        source.read(index)


def seeds(folder: Path) -> list[Path]:
    from fixtures.rosbags import write_bag

    write_bag(folder / "a.bag", "ros1", frames=2)
    write_bag(folder / "b.bag", "ros1", frames=1, depth_encoding="32FC1", color_encoding="bgr8", tf=None,
              depth_topic="/camera/aligned_depth_to_color/image_raw")
    return sorted(folder.glob("*.bag"))


TARGET = Target("rosbag", "recording.bag", parse, seeds)

if __name__ == "__main__":
    main(TARGET)
