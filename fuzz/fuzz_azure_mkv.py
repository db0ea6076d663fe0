"""Fuzz target: an Azure Kinect ``.mkv`` recording: its tracks, tags, calibration and first frames (``azure_kinect``).

The target indexes the recording (FFmpeg's demuxer, the tags, calibration.json and its checks)
and decodes the first frames' blocks, but does not register them: atheris 3.0 keeps every
numpy array a traced comparison returns (100 MB after 100 comparisons of 1M-element arrays,
measured), so the lens model and the splatting would run out of the memory bound after a few
thousand inputs for reasons of the fuzzer's own. Their inputs are bounded by
``parse_calibration``'s checks instead, which this target does reach.
"""
from pathlib import Path

from runner import Target, main

from dmzoo.data.layouts.azure_kinect import AzureKinectSource


def parse(path: Path) -> None:
    source = AzureKinectSource(path)
    for index in range(min(len(source), 2)):
        source._read(source.entries[index])


def seeds(folder: Path) -> list[Path]:
    from fixtures.recordings_mkv import write_azure_mkv

    write_azure_mkv(folder / "a.mkv", frames=1, color_format="MJPG")
    write_azure_mkv(folder / "b.mkv", frames=2, color_format="MJPG", depth_payloads=[bytes(64)] * 2)
    write_azure_mkv(folder / "c.mkv", frames=1, color_format="MJPG", depth_delay_ns=20_000_000, calibration=None)
    return sorted(folder.glob("*.mkv"))


TARGET = Target("azure_mkv", "recording.mkv", parse, seeds)

if __name__ == "__main__":
    main(TARGET)
