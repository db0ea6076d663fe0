"""The paper's figure of sensor-emulation strategies, on the embedded sample or your own frame.

Panels: RGB, the original depth, then its Felzenszwalb, quickshift, SLIC and uniform (500
points) emulations with the default parameters. Writes one PNG into ``--out`` and prints each
depth panel's hole statistics (dmzoo.data.holes.hole_statistics) as a table. ``--calibrate F``
also prints, per segmenter, the area threshold that keeps the share F of the valid depth: the
measurement behind the default thresholds (F = 0.8 on the embedded sample).

    python -m dmzoo.recipes.sampling_strategies --out figures/
    python -m dmzoo.recipes.sampling_strategies --out figures/ --dataset nyuv2 --data-root /data/nyuv2
    python -m dmzoo.recipes.sampling_strategies --out figures/ --rgb frame.jpg --depth frame.png \\
        --depth-scale 1000

With ``--dataset``, the frame is test frame ``--index`` of that DataModule and the original
panel is its real sensor depth (the paper's figure uses a NYUv2 raw frame).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy import ndimage  # noqa: E402

from dmzoo.data.emulation.holes import hole_statistics  # noqa: E402
from dmzoo.data.io import read_depth_array, read_rgb, resize_depth, resize_rgb  # noqa: E402
from dmzoo.data.registry import get_datamodule, list_datamodules  # noqa: E402
from dmzoo.data.sample import load_motorcycle  # noqa: E402
from dmzoo.data.emulation import (  # noqa: E402
    FelzenszwalbSegmenter,
    QuickshiftSegmenter,
    SlicSegmenter,
    build_emulator,
    calibrate_area_threshold,
    seeded_rng,
)

STRATEGIES = ("felzenszwalb", "quickshift", "slic", "uniform")
COLUMNS = ("valid_fraction", "hole_count", "hole_area_p50_px", "hole_area_p90_px",
           "hole_area_weighted_median_px", "isolated_missing_fraction", "edge_missing_fraction")
HEADERS = ("valid", "holes", "area p50", "area p90", "px-wtd med", "isolated", "at edge")


def working_frame(rgb: np.ndarray, depth: np.ndarray, height: int, width: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Scale to ``height`` rows (aspect kept), then centre-crop to ``width`` columns."""
    scaled_width = max(width, int(round(rgb.shape[1] * height / rgb.shape[0])))
    rgb = resize_rgb(np.ascontiguousarray(rgb), (height, scaled_width))
    depth = resize_depth(np.ascontiguousarray(depth), (height, scaled_width))
    left = (scaled_width - width) // 2
    return (np.ascontiguousarray(rgb[:, left:left + width]),
            np.ascontiguousarray(depth[:, left:left + width]))


def print_table(panels: dict[str, np.ndarray]) -> None:
    print(f"{'panel':<14}" + "".join(f"{h:>12}" for h in HEADERS))
    for name, depth in panels.items():
        stats = hole_statistics(depth)
        cells = []
        for column in COLUMNS:
            value = stats[column]
            cells.append(f"{value:>12.1%}" if column.endswith("fraction") else f"{value:>12.0f}")
        print(f"{name:<14}" + "".join(cells))
    print("(areas in pixels; 'px-wtd med': the hole size the median missing pixel lies in; "
          "'isolated': missing pixels that are 1-pixel holes; 'at edge': missing pixels in "
          "holes touching the border)")


def draw(rgb: np.ndarray, panels: dict[str, np.ndarray], path: Path, title: str) -> None:
    valid = np.concatenate([d[d > 0] for d in panels.values()])
    low, high = np.percentile(valid, [1, 99]) if valid.size else (0.0, 1.0)
    cmap = plt.get_cmap("turbo").copy()
    cmap.set_bad("black")
    figure, axes = plt.subplots(2, 3, figsize=(13, 7))
    axes[0, 0].imshow(rgb)
    axes[0, 0].set_title("RGB")
    for axis, (name, depth) in zip(axes.ravel()[1:], panels.items()):
        shown = depth
        label = name
        if name == "uniform":  # 500 single pixels vanish at print size: enlarge them to 3x3
            shown = ndimage.grey_dilation(depth, size=(3, 3))
            label = "uniform (500 points, drawn 3x3)"
        axis.imshow(np.ma.masked_less_equal(shown, 0), cmap=cmap, vmin=low, vmax=high)
        axis.set_title(f"{label}: {float((depth > 0).mean()):.0%} valid")
    for axis in axes.ravel():
        axis.set_axis_off()
    figure.suptitle(title)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="folder for the PNG")
    parser.add_argument("--rgb", type=Path, help="your own colour image (default: embedded sample)")
    parser.add_argument("--depth", type=Path, help="its depth (.png, .tif or .npy), with --rgb")
    parser.add_argument("--dataset", choices=[n for n in list_datamodules() if n != "sample"],
                        help="take the frame from this dataset's DataModule (with --data-root)")
    parser.add_argument("--data-root", type=Path, help="the dataset root, with --dataset")
    parser.add_argument("--index", type=int, default=0, help="which test frame of --dataset")
    parser.add_argument("--depth-scale", type=float, default=1000.0,
                        help="stored units per metre of --depth (1000 = millimetres)")
    parser.add_argument("--height", type=int, default=256, help="working height in pixels")
    parser.add_argument("--width", type=int, default=320, help="working width in pixels")
    parser.add_argument("--seed", type=int, default=0, help="seed of the corruptions")
    parser.add_argument("--calibrate", type=float, metavar="F",
                        help="also print each segmenter's threshold keeping F of the valid depth")
    args = parser.parse_args(argv)
    if (args.rgb is None) != (args.depth is None):
        parser.error("--rgb and --depth go together")
    if (args.dataset is None) != (args.data_root is None):
        parser.error("--dataset and --data-root go together")
    if args.dataset is not None:
        frames = get_datamodule(args.dataset)(args.data_root).discover("test").source
        if not 0 <= args.index < len(frames):
            parser.error(f"--index {args.index} is out of range: the {args.dataset} test split has "
                         f"{len(frames)} frames")
        frame = frames.load(args.index)
        if frame.sensor is None:
            parser.error(f"{args.dataset} frame {frame.name} has no sensor depth to emulate from")
        rgb, depth = frame.rgb, frame.sensor
        source = f"{args.dataset} {frame.name}"
    elif args.rgb is None:
        rgb, depth = load_motorcycle()
        source = "embedded Middlebury Motorcycle"
    else:
        rgb, depth = read_rgb(args.rgb), read_depth_array(args.depth, args.depth_scale)
        if rgb.shape[:2] != depth.shape:
            parser.error(f"--rgb is {rgb.shape[0]}x{rgb.shape[1]} but --depth is "
                         f"{depth.shape[0]}x{depth.shape[1]}; give a registered pair")
        source = args.rgb.name
    rgb, depth = working_frame(rgb, depth, args.height, args.width)

    panels = {"original": depth}
    for index, name in enumerate(STRATEGIES):
        panels[name] = build_emulator(name)(rgb, depth, seeded_rng(args.seed, index))
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "sampling_strategies.png"
    draw(rgb, panels, path, f"Sensor emulation strategies ({source}, {args.height}x{args.width})")
    print(f"wrote {path}")
    print_table(panels)

    if args.calibrate is not None:
        print(f"area thresholds keeping {args.calibrate:.0%} of the valid depth "
              f"(fraction of the image, and pixels at {args.height}x{args.width}):")
        for segmenter in (FelzenszwalbSegmenter(), QuickshiftSegmenter(), SlicSegmenter()):
            threshold = calibrate_area_threshold(segmenter, [(rgb, depth)], args.calibrate)
            print(f"  {segmenter!r}: {threshold:.5f} ({threshold * depth.size:.0f} px)")


if __name__ == "__main__":
    main()
