"""Fuzz target: a ROS 2 ``.mcap`` storage file of depth and colour image topics (``rosbag``)."""
from pathlib import Path

from fuzz_rosbag import parse
from runner import Target, main


def seeds(folder: Path) -> list[Path]:
    from fixtures.rosbags import write_bag

    write_bag(folder / "a", "mcap", frames=2)
    write_bag(folder / "b", "mcap", frames=1, depth_encoding="32FC1", color_encoding="rgba8",
              depth_topic="/camera/aligned_depth_to_color/image_raw")
    return sorted(folder.glob("*/*.mcap"))


TARGET = Target("rosbag_mcap", "recording.mcap", parse, seeds)

if __name__ == "__main__":
    main(TARGET)
