"""Sensor emulation throughput at 256x320, one core: cold (first visit) vs warm (later epochs).

Cold: every call has a key the cache has never seen, so the image is segmented (the reference,
uncached path plus the cost of storing the result). Warm (memory): the same keys again, served
from the in-process LRU. Warm (disk): a fresh cache object reading the on-disk tier, as another
DataLoader worker or a later run would. Rates are samples per CPU-second of this process, so
other load on the machine does not distort them. Target: warm Felzenszwalb >= 10x cold.

    python benchmarks/sampling.py [--warm-repeats 200]
    python benchmarks/sampling.py --quick    # seconds: checks that it runs
"""
from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402

from dmzoo.data.io import resize_depth, resize_rgb  # noqa: E402
from dmzoo.data.sample import load_motorcycle  # noqa: E402
from dmzoo.data.emulation import SegmentationCache, build_emulator, seeded_rng  # noqa: E402

HEIGHT, WIDTH = 256, 320


def sample_256x320() -> tuple[np.ndarray, np.ndarray]:
    """The embedded sample scaled to 256 rows (aspect kept) and centre-cropped to 320 columns."""
    rgb, depth = load_motorcycle()
    scaled_width = int(round(rgb.shape[1] * HEIGHT / rgb.shape[0]))
    rgb = resize_rgb(rgb, (HEIGHT, scaled_width))
    depth = resize_depth(depth, (HEIGHT, scaled_width))
    left = (scaled_width - WIDTH) // 2
    return (np.ascontiguousarray(rgb[:, left:left + WIDTH]),
            np.ascontiguousarray(depth[:, left:left + WIDTH]))


def variants(rgb: np.ndarray, depth: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Four distinct images (the flips), so that keys really name different pixels."""
    flips = [(slice(None), slice(None)), (slice(None), slice(None, None, -1)),
             (slice(None, None, -1), slice(None)), (slice(None, None, -1), slice(None, None, -1))]
    return [(np.ascontiguousarray(rgb[f]), np.ascontiguousarray(depth[f])) for f in flips]


def rate(calls: int, run: Callable[[int], np.ndarray]) -> tuple[float, float]:
    """(samples per CPU-second, mean valid fraction) of ``calls`` calls of ``run(i)``."""
    valid = 0.0
    start = time.process_time()
    for i in range(calls):
        valid += float((run(i) > 0).mean())
    return calls / (time.process_time() - start), valid / calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warm-repeats", type=int, default=200, help="warm calls per emulator")
    parser.add_argument("--quick", action="store_true",
                        help="1 cold and 4 warm calls per emulator: checks that it runs")
    args = parser.parse_args()
    images = variants(*sample_256x320())
    cold_calls = {"felzenszwalb": 8, "quickshift": 4, "slic": 8}
    if args.quick:
        args.warm_repeats, cold_calls = 4, dict.fromkeys(cold_calls, 1)
    rows = []
    with tempfile.TemporaryDirectory() as directory:
        for name in ("felzenszwalb", "quickshift", "slic"):
            memory = SegmentationCache()
            disk = SegmentationCache(directory=os.path.join(directory, name))
            emulator = build_emulator(name, cache=memory)
            with_disk = build_emulator(name, cache=disk)
            count = cold_calls[name]

            def visit(i: int, emulator=emulator, key_offset: int = 0) -> np.ndarray:
                rgb, depth = images[i % len(images)]
                return emulator(rgb, depth, seeded_rng(0, i), key=key_offset + i)

            cold, valid = rate(count, lambda i: visit(i, key_offset=10_000))  # all misses
            warm, _ = rate(args.warm_repeats, lambda i: visit(i % count, key_offset=10_000))
            for i in range(count):  # fill the disk tier, then read it with an empty memory tier
                visit(i, with_disk)
            fresh = SegmentationCache(directory=disk.directory)
            reader = build_emulator(name, cache=fresh)
            warm_disk, _ = rate(count, lambda i: visit(i, reader))
            assert memory.misses == count and fresh.disk_hits == count and fresh.misses == 0
            rows.append((name, cold, warm, warm_disk, valid))
        for name in ("uniform", "blurred_noise", "none"):
            emulator = build_emulator(name)
            speed, valid = rate(args.warm_repeats,
                                lambda i, e=emulator: e(*images[i % len(images)], seeded_rng(0, i)))
            rows.append((name, speed, speed, speed, valid))

    print(f"Sensor emulation at {HEIGHT}x{WIDTH} on one core (samples per CPU-second; "
          f"embedded Middlebury sample, {float((images[0][1] > 0).mean()):.1%} valid before)")
    header = (f"{'emulator':<14} {'cold':>9} {'warm (mem)':>11} {'warm (disk)':>12} "
              f"{'warm/cold':>10} {'valid after':>12}")
    print(header)
    print("-" * len(header))
    for name, cold, warm, warm_disk, valid in rows:
        ratio = f"{warm / cold:.1f}x" if name in cold_calls else "n/a"
        print(f"{name:<14} {cold:>9.1f} {warm:>11.1f} {warm_disk:>12.1f} {ratio:>10} {valid:>12.1%}")
    print("(uniform, blurred_noise and none segment nothing: one rate in every column)")


if __name__ == "__main__":
    main()
