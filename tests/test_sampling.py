"""Tests of sensor emulation (dmzoo.data.emulation) and hole statistics (dmzoo.data.emulation.holes)."""
from __future__ import annotations

import pickle
from dataclasses import dataclass

import albumentations as A
import numpy as np
import pytest
import skimage.filters
import torch

from dmzoo.data.emulation.holes import compare_hole_maps, hole_statistics
from dmzoo.data.io import resize_depth, resize_rgb
from dmzoo.data.sample import load_motorcycle
from dmzoo.data.emulation import (
    BlurredNoiseCorruption,
    ComposeEmulators,
    EmulateSensor,
    FelzenszwalbSegmenter,
    IdentityEmulator,
    QuickshiftSegmenter,
    SegmentAreaMasking,
    SegmentationCache,
    Segments,
    SlicSegmenter,
    UniformPointSampling,
    UniformSpatter,
    build_emulator,
    calibrate_area_threshold,
    list_emulators,
    seeded_rng,
    shared_cache,
)


@dataclass(frozen=True)
class FixedSegmenter:
    """A segmenter that returns a given label map: the segments are known exactly."""

    labels: tuple[tuple[int, ...], ...]

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        return np.array(self.labels, dtype=np.int64)


# A 4x6 image in four segments of areas 2 (label 0), 4 (label 1), 6 (label 2), 12 (label 3).
KNOWN_LABELS = ((0, 0, 1, 1, 2, 2),
                (1, 1, 2, 2, 2, 2),
                (3, 3, 3, 3, 3, 3),
                (3, 3, 3, 3, 3, 3))


def ramp_depth(height: int, width: int) -> np.ndarray:
    """A depth map in metres whose every pixel is valid and distinct: 1.0, 1.01, 1.02, ..."""
    return (1.0 + 0.01 * np.arange(height * width, dtype=np.float32)).reshape(height, width)


def block_image() -> tuple[np.ndarray, np.ndarray]:
    """A 32x40 image of flat colour blocks with known areas, and where each block lies.

    Blocks: background (everything else), a 16x20 block (320 px), a 4x5 block (20 px) and a
    2x3 block (6 px), each a distinct flat colour.
    """
    rgb = np.zeros((32, 40, 3), dtype=np.uint8)
    rgb[:] = (200, 30, 30)
    block_id = np.zeros((32, 40), dtype=np.int64)
    blocks = [(np.s_[2:18, 2:22], (30, 200, 30)),
              (np.s_[22:26, 28:33], (30, 30, 200)),
              (np.s_[5:7, 30:33], (230, 230, 30))]
    for ident, (region, colour) in enumerate(blocks, start=1):
        rgb[region] = colour
        block_id[region] = ident
    return rgb, block_id


def embedded_sample(height: int = 48, width: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """The Middlebury motorcycle (RGB uint8, depth float32 metres, 0 = no ground truth), small."""
    rgb, depth = load_motorcycle()
    return resize_rgb(rgb, (height, width)), resize_depth(depth, (height, width))


# --------------------------------------------------------------------------------------------
# z_g: the segment-area rule
# --------------------------------------------------------------------------------------------

def test_segment_area_rule_zeroes_exactly_the_small_segments() -> None:
    rgb = np.zeros((4, 6, 3), dtype=np.uint8)
    depth = ramp_depth(4, 6)
    labels = np.array(KNOWN_LABELS)
    # threshold 6 px = 0.25 of 24 px: segments of 2 and 4 px go, the 6 px one is kept (not below).
    masking = SegmentAreaMasking(FixedSegmenter(KNOWN_LABELS), area_threshold=0.25)
    out = masking(rgb, depth, np.random.default_rng(0))
    expected = np.where(np.isin(labels, [2, 3]), depth, 0.0)
    np.testing.assert_array_equal(out, expected)
    assert out.dtype == np.float32
    # Just above 6 px the 6 px segment goes too; a threshold of 0 keeps everything.
    out = SegmentAreaMasking(FixedSegmenter(KNOWN_LABELS), area_threshold=6.5 / 24)(
        rgb, depth, np.random.default_rng(0))
    np.testing.assert_array_equal(out, np.where(labels == 3, depth, 0.0))
    out = SegmentAreaMasking(FixedSegmenter(KNOWN_LABELS), area_threshold=0.0)(
        rgb, depth, np.random.default_rng(0))
    np.testing.assert_array_equal(out, depth)


def test_segment_area_masking_keeps_existing_zeros_and_leaves_input_alone() -> None:
    rgb = np.zeros((4, 6, 3), dtype=np.uint8)
    depth = ramp_depth(4, 6)
    depth[3, 5] = 0.0
    before = depth.copy()
    out = SegmentAreaMasking(FixedSegmenter(KNOWN_LABELS), 0.25)(rgb, depth, np.random.default_rng(0))
    assert out[3, 5] == 0.0
    np.testing.assert_array_equal(depth, before)
    assert out is not depth


def test_random_area_threshold_is_drawn_from_its_range() -> None:
    rgb = np.zeros((4, 6, 3), dtype=np.uint8)
    depth = ramp_depth(4, 6)
    # Thresholds in [3, 5) px: the 2 px segment always goes, the 4 px one exactly when the
    # draw is above 4 px, i.e. with probability 1/2.
    masking = SegmentAreaMasking(FixedSegmenter(KNOWN_LABELS), area_threshold=(3 / 24, 5 / 24))
    rng = np.random.default_rng(1)
    dropped_four = 0
    draws = 400
    for _ in range(draws):
        out = masking(rgb, depth, rng)
        assert (out[0, :2] == 0).all() and (out[2:] > 0).all()
        dropped_four += bool(out[0, 2] == 0)
    assert abs(dropped_four - draws / 2) < 5 * np.sqrt(draws / 4)


def test_felzenszwalb_segments_flat_blocks_and_drops_the_small_ones() -> None:
    rgb, block_id = block_image()
    depth = ramp_depth(32, 40)
    segments = Segments.from_labels(FelzenszwalbSegmenter(scale=1.0, sigma=0.0, min_size=1)(rgb))
    # Each flat block is one segment.
    for ident in range(4):
        assert np.unique(segments.labels[block_id == ident]).size == 1
    assert np.unique(segments.labels).size == 4
    # Blocks of 20 and 6 px are below a 21 px threshold; the 320 px block and background stay.
    masking = SegmentAreaMasking(FelzenszwalbSegmenter(scale=1.0, sigma=0.0, min_size=1),
                                 area_threshold=21 / depth.size)
    out = masking(rgb, depth, np.random.default_rng(0))
    np.testing.assert_array_equal(out, np.where(np.isin(block_id, [2, 3]), 0.0, depth))


@pytest.mark.parametrize("segmenter", [FelzenszwalbSegmenter(), QuickshiftSegmenter(),
                                       SlicSegmenter(n_segments=50)])
def test_segmenters_partition_the_image(segmenter) -> None:
    rgb, _ = embedded_sample(32, 40)
    segments = Segments.from_labels(segmenter(rgb))
    assert segments.labels.shape == (32, 40)
    assert segments.areas.sum() == 32 * 40
    np.testing.assert_array_equal(segments.area_map(),
                                  np.bincount(segments.labels.ravel())[segments.labels])
    assert np.unique(segments.labels).size > 1


# --------------------------------------------------------------------------------------------
# z_n and the baselines
# --------------------------------------------------------------------------------------------

def test_uniform_spatter_rate_is_statistically_right_and_uniform() -> None:
    rgb = np.zeros((200, 250, 3), dtype=np.uint8)
    depth = np.full((200, 250), 2.0, dtype=np.float32)
    rate = 0.1
    out = UniformSpatter(rate)(rgb, depth, np.random.default_rng(0))
    zeroed = out == 0
    n = depth.size
    assert abs(zeroed.sum() - rate * n) < 5 * np.sqrt(n * rate * (1 - rate))
    # Uniform over the image: each quadrant loses the same share.
    for quadrant in (zeroed[:100, :125], zeroed[:100, 125:], zeroed[100:, :125], zeroed[100:, 125:]):
        m = quadrant.size
        assert abs(quadrant.sum() - rate * m) < 5 * np.sqrt(m * rate * (1 - rate))
    np.testing.assert_array_equal(out[~zeroed], depth[~zeroed])
    # Rates 0 and 1 are exact.
    np.testing.assert_array_equal(UniformSpatter(0.0)(rgb, depth, np.random.default_rng(0)), depth)
    assert not UniformSpatter(1.0)(rgb, depth, np.random.default_rng(0)).any()


def test_uniform_spatter_rate_range_draws_a_rate_per_call() -> None:
    rgb = np.zeros((100, 100, 3), dtype=np.uint8)
    depth = np.ones((100, 100), dtype=np.float32)
    spatter = UniformSpatter((0.05, 0.25))
    rng = np.random.default_rng(3)
    fractions = np.array([(spatter(rgb, depth, rng) == 0).mean() for _ in range(200)])
    assert fractions.min() > 0.04 and fractions.max() < 0.26
    assert abs(fractions.mean() - 0.15) < 0.015  # std of the mean of U(0.05, 0.25): 0.004
    assert fractions.std() > 0.04  # a rate per call, not one rate (that would give ~0.003)


def test_uniform_point_sampling_keeps_n_valid_points_uniformly() -> None:
    rgb = np.zeros((5, 8, 3), dtype=np.uint8)
    depth = ramp_depth(5, 8)
    depth[::2] = 0.0  # 16 valid pixels in rows 1 and 3
    sampler = UniformPointSampling(num_points=4)
    rng = np.random.default_rng(0)
    draws = 2000
    counts = np.zeros(depth.shape)
    for _ in range(draws):
        out = sampler(rgb, depth, rng)
        kept = out > 0
        assert kept.sum() == 4
        np.testing.assert_array_equal(out[kept], depth[kept])
        counts += kept
    assert (counts[::2] == 0).all()
    # Each valid pixel is kept with probability 4 / 16.
    p = 4 / 16
    assert np.abs(counts[1::2] - draws * p).max() < 5 * np.sqrt(draws * p * (1 - p))
    # Fewer valid pixels than points: all are kept.
    np.testing.assert_array_equal(UniformPointSampling(500)(rgb, depth, rng), depth)


def test_blurred_noise_void_holes_are_30_percent_and_blobby() -> None:
    rgb = np.zeros((96, 128, 3), dtype=np.uint8)
    depth = np.full((96, 128), 3.0, dtype=np.float32)
    corruption = BlurredNoiseCorruption(void_fraction=0.3, deform_fraction=0.0, range_cut=False)
    out = corruption(rgb, depth, np.random.default_rng(0))
    assert abs((out == 0).mean() - 0.3) < 2 / depth.size
    np.testing.assert_array_equal(out[out > 0], 3.0)
    # Blurred with sigma 8: a few large blobs, unlike 30 % independent speckle.
    blobs = hole_statistics(out)
    speckle = hole_statistics(UniformSpatter(0.3)(rgb, depth, np.random.default_rng(0)))
    assert blobs["hole_count"] < 40 < speckle["hole_count"]
    assert blobs["hole_area_weighted_median_px"] > 100 > speckle["hole_area_weighted_median_px"]


def test_blurred_noise_deform_sets_one_scaled_mean_value() -> None:
    rgb = np.zeros((96, 128, 3), dtype=np.uint8)
    depth = 1.0 + np.random.default_rng(5).random((96, 128), dtype=np.float32)
    corruption = BlurredNoiseCorruption(void_fraction=0.0, deform_fraction=0.02, range_cut=False)
    for seed in range(5):
        out = corruption(rgb, depth, np.random.default_rng(seed))
        changed = out != depth
        assert abs(changed.sum() - 0.02 * depth.size) <= 2
        values = np.unique(out[changed])
        assert values.size == 1
        ratio = values[0] / depth[changed].mean(dtype=np.float64)
        assert 0.5 - 1e-6 <= ratio <= 2.0 + 1e-6
        assert (out > 0).all()


def test_blurred_noise_range_cut_removes_everything_beyond_a_random_depth() -> None:
    rgb = np.zeros((20, 30, 3), dtype=np.uint8)
    depth = ramp_depth(20, 30)
    corruption = BlurredNoiseCorruption(void_fraction=0.0, deform_fraction=0.0, range_cut=True)
    kept_counts = set()
    for seed in range(20):
        out = corruption(rgb, depth, np.random.default_rng(seed))
        kept = out > 0
        # What survives is every depth up to some cut, in full.
        assert kept.sum() == 0 or depth[kept].max() < depth[~kept].min(initial=np.inf)
        np.testing.assert_array_equal(out[kept], depth[kept])
        kept_counts.add(int(kept.sum()))
    assert len(kept_counts) > 10


def released_corruption(depth: np.ndarray, uniform, deform: float = 0.02, void: float = 0.3) -> np.ndarray:
    """Reference transcription of the authors' loader corruption from its description, on a
    (1, H, W) float32 torch tensor as in their code; ``uniform`` is their NumPy draw
    (``np.random.uniform`` after ``np.random.seed(index)``).

    Range cut: zero depth above ``U * (max - min) + min`` of the valid depth. Deform: blobs where
    sigma-8 blurred noise exceeds its ``1 - deform`` percentile (98th); depth > 1e-4 m there
    becomes their mean times 2^U(-1, 1). Void: blobs above the ``1 - void`` percentile (70th) of
    fresh blurred noise are zeroed.
    """
    raw = torch.tensor(depth)[None]
    valid = raw > 0
    deepest, nearest = raw[valid].max(), raw[valid].min()
    cut = uniform() * (deepest - nearest) + nearest
    raw[raw > cut] = 0

    def blobs(share: float) -> torch.Tensor:
        noise = skimage.filters.gaussian(uniform(size=raw.shape[1:]), sigma=8)
        level = np.percentile(noise.reshape(-1), 100 * (1 - share))
        return torch.tensor(noise)[None] > level

    hit = (raw > 1e-4) & blobs(deform)
    value = raw[hit].mean() * 2 ** (uniform() * 2.0 - 1.0)
    raw[hit] = value
    raw[blobs(void)] = 0
    return raw[0].numpy()


def random_depth(seed: int, height: int, width: int) -> np.ndarray:
    """Float32 metres in [0.5, 8) with about 10 % missing readings (0)."""
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 8.0, (height, width)).astype(np.float32)
    depth[rng.random((height, width)) < 0.1] = 0.0
    return depth


@pytest.mark.parametrize("seed, index, shape", [(0, 0, (40, 56)), (1, 7, (64, 80)), (2, 1234, (120, 160)),
                                                (3, 2 ** 32 - 1, (33, 47))])
def test_blurred_noise_with_frame_index_seeding_is_the_released_corruption_bit_for_bit(seed, index, shape):
    depth = random_depth(seed, *shape)
    rgb = np.zeros((*shape, 3), np.uint8)
    saved = np.random.get_state()
    try:
        np.random.seed(index)  # as the authors' loader does for frame `index`
        expected = released_corruption(depth, np.random.uniform)
    finally:
        np.random.set_state(saved)
    corruption = build_emulator("blurred_noise", seeding="frame_index")
    assert corruption.keyed_by_frame_index
    out = corruption(rgb, depth, np.random.default_rng(99), key=index)  # rng unused
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, expected)
    assert np.count_nonzero(out != expected) == 0
    # dmzoo's default seeding draws the same steps from the generator it is given.
    stream = np.random.default_rng(seed)
    np.testing.assert_array_equal(build_emulator("blurred_noise")(rgb, depth, np.random.default_rng(seed)),
                                  released_corruption(depth, stream.uniform))


def test_blurred_noise_range_cut_compares_with_the_float32_threshold_torch_computes() -> None:
    # A frame whose threshold differs by one float32 step when computed in float64 then rounded.
    low, high = np.float32(0.7), np.float32(6.3)
    draws = [np.random.RandomState(i).uniform() for i in range(200)]
    index = next(i for i, u in enumerate(draws)
                 if np.float32(u) * (high - low) + low != np.float32(u * float(high - low)) + low)
    threshold = (np.random.RandomState(index).uniform() * (torch.tensor(high) - torch.tensor(low))
                 + torch.tensor(low)).numpy()
    depth = np.full((32, 40), 3.0, np.float32)
    depth[0, :2] = low, high
    depth[1:, :3] = np.nextafter(threshold, 0), threshold, np.nextafter(threshold, 10)
    rgb = np.zeros((32, 40, 3), np.uint8)
    saved = np.random.get_state()
    try:
        np.random.seed(index)
        expected = released_corruption(depth, np.random.uniform, deform=0.0, void=0.0)
    finally:
        np.random.set_state(saved)
    out = BlurredNoiseCorruption(deform_fraction=0.0, void_fraction=0.0, seeding="frame_index")(
        rgb, depth, np.random.default_rng(0), key=index)
    assert (out[1:, :2] > 0).all() and (out[1:, 2] == 0).all()  # only depth above the threshold is cut
    np.testing.assert_array_equal(out, expected)


def test_blurred_noise_parameters_and_seeding_errors() -> None:
    corruption = build_emulator("blurred_noise")
    assert (corruption.sigma, corruption.void_fraction, corruption.deform_fraction) == (8.0, 0.3, 0.02)
    assert (corruption.deform_log2_range, corruption.range_cut, corruption.seeding) == (1.0, True, "rng")
    assert not corruption.keyed_by_frame_index
    rgb, depth = np.zeros((8, 8, 3), np.uint8), np.ones((8, 8), np.float32)
    with pytest.raises(ValueError, match=r"seeding='frame_index'.*needs the frame index \(an int >= 0\) as "
                                         r"key, got 'frame.png'"):
        build_emulator("blurred_noise", seeding="frame_index")(rgb, depth, np.random.default_rng(0), key="frame.png")
    with pytest.raises(ValueError, match="seeding must be 'rng'.*or 'frame_index'.*got 'index'"):
        BlurredNoiseCorruption(seeding="index")


def test_blurred_noise_on_a_map_without_valid_depth_returns_it_unchanged() -> None:
    # The release fails here (the maximum of an empty set); dmzoo returns the all-missing map.
    rgb, empty = np.zeros((24, 32, 3), np.uint8), np.zeros((24, 32), np.float32)
    for seeding, key in (("rng", None), ("frame_index", 3)):
        out = BlurredNoiseCorruption(seeding=seeding)(rgb, empty, np.random.default_rng(0), key=key)
        assert out is not empty and out.dtype == np.float32
        np.testing.assert_array_equal(out, empty)


# --------------------------------------------------------------------------------------------
# Randomness
# --------------------------------------------------------------------------------------------

def test_same_seed_same_corruption_and_epochs_differ() -> None:
    rgb, depth = embedded_sample()
    emulator = build_emulator("felzenszwalb", noise_rate=0.05)
    first = emulator(rgb, depth, seeded_rng(7, 3), key=3)
    again = emulator(rgb, depth, seeded_rng(7, 3), key=3)
    np.testing.assert_array_equal(first, again)
    epoch0 = emulator(rgb, depth, seeded_rng(7, 3, epoch=0), key=3)
    epoch1 = emulator(rgb, depth, seeded_rng(7, 3, epoch=1), key=3)
    np.testing.assert_array_equal(epoch0, emulator(rgb, depth, seeded_rng(7, 3, epoch=0), key=3))
    assert not np.array_equal(epoch0, epoch1)
    assert not np.array_equal(first, epoch0)
    assert not np.array_equal(first, emulator(rgb, depth, seeded_rng(7, 4), key=3))
    # A training generator gives a new corruption every visit.
    rng = np.random.default_rng(0)
    assert not np.array_equal(emulator(rgb, depth, rng, key=3), emulator(rgb, depth, rng, key=3))


def test_seeded_rng_streams() -> None:
    a = seeded_rng(1, 2).random(4)
    np.testing.assert_array_equal(a, seeded_rng(1, 2).random(4))
    assert not np.array_equal(a, seeded_rng(2, 1).random(4))
    assert not np.array_equal(a, seeded_rng(1, 2, epoch=0).random(4))
    np.testing.assert_array_equal(seeded_rng(np.int64(1), np.int32(2)).random(4), a)


# --------------------------------------------------------------------------------------------
# Cache
# --------------------------------------------------------------------------------------------

def test_cached_and_uncached_paths_are_identical() -> None:
    rgb, depth = embedded_sample()
    cache = SegmentationCache()
    cached = build_emulator("felzenszwalb", cache=cache)
    uncached = build_emulator("felzenszwalb", cache=SegmentationCache(max_bytes=0))
    for epoch in range(3):
        got = cached(rgb, depth, seeded_rng(0, 5, epoch), key=5)
        want = uncached(rgb, depth, seeded_rng(0, 5, epoch), key=None)
        np.testing.assert_array_equal(got, want)
    assert (cache.misses, cache.hits, len(cache)) == (1, 2, 1)
    # A different image under the same key is detected and recomputed, not served stale.
    flipped_rgb, flipped_depth = rgb[:, ::-1].copy(), depth[:, ::-1].copy()
    got = cached(flipped_rgb, flipped_depth, seeded_rng(0, 5), key=5)
    np.testing.assert_array_equal(got, uncached(flipped_rgb, flipped_depth, seeded_rng(0, 5)))
    assert (cache.misses, cache.hits, len(cache)) == (2, 2, 1)


def test_cache_keys_include_the_segmenter_parameters() -> None:
    rgb, depth = embedded_sample()
    cache = SegmentationCache()
    coarse = FelzenszwalbSegmenter(scale=400.0)
    fine = FelzenszwalbSegmenter(scale=20.0)
    a = cache.segments(coarse, rgb, key=0)
    b = cache.segments(fine, rgb, key=0)
    assert cache.misses == 2 and len(cache) == 2
    np.testing.assert_array_equal(a.labels, Segments.from_labels(coarse(rgb)).labels)
    np.testing.assert_array_equal(b.labels, Segments.from_labels(fine(rgb)).labels)
    assert a.areas.size < b.areas.size
    assert not a.labels.flags.writeable


def test_cache_is_a_bounded_lru() -> None:
    rgb, _ = embedded_sample(16, 20)
    segmenter = FelzenszwalbSegmenter()
    entry = Segments.from_labels(segmenter(rgb)).nbytes
    cache = SegmentationCache(max_bytes=2 * entry)
    for key in (0, 1):
        cache.segments(segmenter, rgb, key)
    cache.segments(segmenter, rgb, 0)  # 0 is now the most recently used
    cache.segments(segmenter, rgb, 2)  # evicts 1
    assert len(cache) == 2 and cache.nbytes == 2 * entry
    hits = cache.hits
    cache.segments(segmenter, rgb, 0)
    assert cache.hits == hits + 1
    misses = cache.misses
    cache.segments(segmenter, rgb, 1)
    assert cache.misses == misses + 1


def test_numpy_and_python_integer_keys_share_an_entry() -> None:
    rgb, _ = embedded_sample(16, 20)
    cache = SegmentationCache()
    segmenter = FelzenszwalbSegmenter()
    cache.segments(segmenter, rgb, 5)
    cache.segments(segmenter, rgb, np.int64(5))
    assert (cache.misses, cache.hits) == (1, 1)
    with pytest.raises(ValueError, match=r"cache key must be hashable.*list"):
        cache.segments(segmenter, rgb, [5])


def test_disk_cache_is_shared_between_cache_objects(tmp_path) -> None:
    rgb, depth = embedded_sample()
    first = SegmentationCache(directory=tmp_path)
    emulator = build_emulator("felzenszwalb", cache=first)
    want = emulator(rgb, depth, seeded_rng(0, 1), key="scene/frame_1")
    assert first.misses == 1 and len(list(tmp_path.glob("*.npz"))) == 1
    second = SegmentationCache(directory=tmp_path)  # e.g. another DataLoader worker or run
    got = build_emulator("felzenszwalb", cache=second)(rgb, depth, seeded_rng(0, 1),
                                                       key="scene/frame_1")
    np.testing.assert_array_equal(got, want)
    assert (second.disk_hits, second.misses) == (1, 0)
    # A corrupt file is recomputed and rewritten.
    next(tmp_path.glob("*.npz")).write_bytes(b"not an npz")
    third = SegmentationCache(directory=tmp_path)
    got = build_emulator("felzenszwalb", cache=third)(rgb, depth, seeded_rng(0, 1),
                                                      key="scene/frame_1")
    np.testing.assert_array_equal(got, want)
    assert (third.disk_hits, third.misses) == (0, 1)


def test_a_cache_write_that_fails_leaves_no_file(tmp_path, monkeypatch) -> None:
    """Entries are written through dmzoo.atomic: a failure mid-write removes the temporary."""
    rgb, _ = embedded_sample()

    def fail(handle, **arrays):
        handle.write(b"PK\x03\x04 half an npz")
        raise OSError("No space left on device")

    monkeypatch.setattr(np, "savez_compressed", fail)
    with pytest.raises(OSError, match="No space left on device"):
        SegmentationCache(directory=tmp_path).segments(FelzenszwalbSegmenter(), rgb, key="scene/frame_1")
    assert list(tmp_path.iterdir()) == []


def test_a_folder_as_cache_is_a_shared_disk_tier_that_config_files_can_name(tmp_path) -> None:
    rgb, depth = embedded_sample()
    for name in ("felzenszwalb", "quickshift", "slic"):
        folder = tmp_path / name
        first = build_emulator(name, cache=str(folder))
        cache = first.stages[0].cache
        assert isinstance(cache, SegmentationCache) and cache.directory == folder
        want = first(rgb, depth, seeded_rng(0, 1), key="scene/frame_1")
        assert cache.misses == 1 and len(list(folder.glob("*.npz"))) == 1
        worker = pickle.loads(pickle.dumps(build_emulator(name, cache=folder)))  # a DataLoader worker's copy
        np.testing.assert_array_equal(worker(rgb, depth, seeded_rng(0, 1), key="scene/frame_1"), want)
        assert (worker.stages[0].cache.disk_hits, worker.stages[0].cache.misses) == (1, 0)


def test_emulators_pickle_with_an_empty_cache() -> None:
    rgb, depth = embedded_sample()
    emulator = build_emulator("felzenszwalb", cache=SegmentationCache())
    want = emulator(rgb, depth, seeded_rng(0, 0), key=0)
    clone = pickle.loads(pickle.dumps(emulator))
    clone_cache = clone.stages[0].cache
    assert len(clone_cache) == 0 and len(emulator.stages[0].cache) == 1
    np.testing.assert_array_equal(clone(rgb, depth, seeded_rng(0, 0), key=0), want)
    for name in list_emulators():
        pickle.loads(pickle.dumps(build_emulator(name)))


def test_default_emulators_share_the_process_cache() -> None:
    rgb, depth = embedded_sample()
    first, second = build_emulator("felzenszwalb"), build_emulator("felzenszwalb")
    assert first.stages[0].cache is second.stages[0].cache is shared_cache()
    misses = shared_cache().misses
    key = ("shared-cache-test", rgb.shape)
    got = first(rgb, depth, seeded_rng(0, 0), key=key)
    np.testing.assert_array_equal(second(rgb, depth, seeded_rng(0, 0), key=key), got)
    assert shared_cache().misses == misses + 1  # the second emulator reused the first one's segments
    # Pickled (a DataLoader worker), the shared cache is the receiving process's own, not a copy.
    assert pickle.loads(pickle.dumps(first)).stages[0].cache is shared_cache()


# --------------------------------------------------------------------------------------------
# Registry, composition, calibration
# --------------------------------------------------------------------------------------------

def test_registry_names_and_defaults() -> None:
    assert list_emulators() == ["felzenszwalb", "quickshift", "slic", "uniform", "blurred_noise",
                                "none"]
    emulator = build_emulator("felzenszwalb")
    masking, spatter = emulator.stages
    assert isinstance(masking, SegmentAreaMasking) and isinstance(spatter, UniformSpatter)
    assert masking.segmenter == FelzenszwalbSegmenter(scale=100.0, sigma=0.8, min_size=20)
    assert masking.area_threshold == (0.0011, 0.0011) and spatter.rate == (0.01, 0.01)
    assert build_emulator("uniform").num_points == 500
    assert isinstance(build_emulator("none"), IdentityEmulator)
    assert build_emulator("slic", n_segments=99).stages[0].segmenter.n_segments == 99


def test_every_emulator_returns_a_new_sensor_like_map() -> None:
    rgb, depth = embedded_sample()
    before = depth.copy()
    for name in list_emulators():
        out = build_emulator(name)(rgb, depth, np.random.default_rng(0), key=0)
        assert out.shape == depth.shape and out.dtype == np.float32 and out is not depth
        np.testing.assert_array_equal(depth, before)
        assert not (out[depth == 0] != 0).any()  # missing input stays missing
        if name != "blurred_noise":  # the only one that also moves values (deform outliers)
            kept = out > 0
            np.testing.assert_array_equal(out[kept], depth[kept])
    np.testing.assert_array_equal(build_emulator("none")(rgb, depth, np.random.default_rng(0)), depth)


def test_compose_applies_stages_in_order() -> None:
    rgb = np.zeros((4, 6, 3), dtype=np.uint8)
    depth = ramp_depth(4, 6)
    masking = SegmentAreaMasking(FixedSegmenter(KNOWN_LABELS), 0.25)
    spatter = UniformSpatter(0.5)
    out = ComposeEmulators(masking, spatter)(rgb, depth, np.random.default_rng(9))
    manual = spatter(rgb, masking(rgb, depth, np.random.default_rng(9)), np.random.default_rng(9))
    np.testing.assert_array_equal(out, manual)


def test_calibrate_area_threshold_on_known_segments() -> None:
    rgb = np.zeros((4, 6, 3), dtype=np.uint8)
    depth = ramp_depth(4, 6)
    depth[2:] = 0.0  # segment 3 (12 px) has no valid depth: 12 valid px, in segments 2, 4, 6 px
    segmenter = FixedSegmenter(KNOWN_LABELS)
    # Keeping areas >= 4 px retains (4 + 6) / 12; >= 6 px retains 6 / 12; >= 2 px all.
    assert calibrate_area_threshold(segmenter, [(rgb, depth)], 0.8) == 4 / 24
    assert calibrate_area_threshold(segmenter, [(rgb, depth)], 0.5) == 6 / 24
    assert calibrate_area_threshold(segmenter, [(rgb, depth)], 1.0) == 2 / 24
    threshold = calibrate_area_threshold(segmenter, [(rgb, depth)], 0.8)
    out = SegmentAreaMasking(segmenter, threshold)(rgb, depth, np.random.default_rng(0))
    assert (out > 0).sum() == 10


# --------------------------------------------------------------------------------------------
# Albumentations
# --------------------------------------------------------------------------------------------

def test_emulate_sensor_composes_with_geometric_augmentation() -> None:
    rgb, gt = embedded_sample()
    emulator = build_emulator("felzenszwalb")
    transform = A.Compose([EmulateSensor(emulator, source_key="gt", mask_key="mask"),
                           A.HorizontalFlip(p=1.0)],
                          additional_targets={"depth": "mask", "gt": "mask"})
    out = transform(image=rgb, gt=gt, key=11, rng=seeded_rng(0, 11))
    emulated = emulator(rgb, gt, seeded_rng(0, 11), key=11)
    np.testing.assert_array_equal(out["depth"], emulated[:, ::-1])
    np.testing.assert_array_equal(out["gt"], gt[:, ::-1])
    np.testing.assert_array_equal(out["image"], rgb[:, ::-1])
    np.testing.assert_array_equal(out["mask"], (emulated[:, ::-1] > 0).astype(np.uint8))
    # Channel-last depth keeps its layout; the transform's own generator is used without rng.
    out = A.Compose([EmulateSensor(build_emulator("uniform", num_points=50))],
                    additional_targets={"depth": "mask"}, seed=0)(image=rgb, depth=gt[..., None])
    assert out["depth"].shape == gt.shape + (1,) and (out["depth"] > 0).sum() == 50
    strict = A.Compose([EmulateSensor(emulator, source_key="gt")],
                       additional_targets={"depth": "mask", "gt": "mask"}, strict=True)
    out = strict(image=rgb, gt=gt, key=11, rng=seeded_rng(0, 11))
    np.testing.assert_array_equal(out["depth"], emulated)
    clone = pickle.loads(pickle.dumps(transform))
    again = clone(image=rgb, gt=gt, key=11, rng=seeded_rng(0, 11))
    np.testing.assert_array_equal(again["depth"], emulated[:, ::-1])


# --------------------------------------------------------------------------------------------
# Hole statistics
# --------------------------------------------------------------------------------------------

def test_hole_statistics_of_a_constructed_map() -> None:
    depth = np.ones((10, 12), dtype=np.float32)
    depth[4, 5] = 0.0                   # hole A: 1 px, interior
    depth[0:2, 0:3] = 0.0               # hole B: 6 px, touches the border
    depth[6, 2:5] = 0.0                 # hole C: L shape, 4 px
    depth[7, 2] = 0.0
    depth[2, 8] = 0.0                   # holes D, E: diagonal pair, 1 px each with 4-neighbours
    depth[3, 9] = 0.0
    stats = hole_statistics(depth)
    # Areas: 1, 6, 4, 1, 1 -> sorted 1, 1, 1, 4, 6; 13 missing pixels.
    assert stats["valid_fraction"] == pytest.approx(1 - 13 / 120)
    assert stats["hole_count"] == 5
    assert stats["holes_per_megapixel"] == pytest.approx(5e6 / 120)
    assert stats["hole_area_p50_px"] == 1.0
    assert stats["hole_area_p90_px"] == pytest.approx(np.quantile([1, 1, 1, 4, 6], 0.9))
    assert stats["hole_area_max_px"] == 6.0
    # Missing pixels sorted by hole size: 1, 1, 1, 4x4, 6x6 -> the 7th of 13 lies in the 4 px hole.
    assert stats["hole_area_weighted_median_px"] == 4.0
    assert stats["isolated_missing_fraction"] == pytest.approx(3 / 13)
    assert stats["edge_hole_fraction"] == pytest.approx(1 / 5)
    assert stats["edge_missing_fraction"] == pytest.approx(6 / 13)
    assert (stats["height"], stats["width"]) == (10.0, 12.0)
    # 8-neighbour connectivity joins the diagonal pair.
    assert hole_statistics(depth, connectivity=2)["hole_count"] == 4


def test_hole_statistics_without_holes() -> None:
    stats = hole_statistics(np.ones((3, 4), dtype=np.float32))
    assert stats["valid_fraction"] == 1.0 and stats["hole_count"] == 0
    assert stats["edge_missing_fraction"] == 0.0 and stats["hole_area_max_px"] == 0.0


def test_compare_hole_maps() -> None:
    rng = np.random.default_rng(0)
    reference = np.where(rng.random((40, 50)) < 0.2, 0.0, 1.0).astype(np.float32)
    same = compare_hole_maps(reference, reference)
    assert same == {"valid_fraction_difference": 0.0, "holes_per_megapixel_ratio": 1.0,
                    "hole_area_ks": 0.0, "edge_missing_fraction_difference": 0.0,
                    "missing_iou": 1.0}
    # Nearest-neighbour upsampling x2: same holes as fractions of the image, a quarter of the
    # density per pixel; sizes differ so no IoU.
    upsampled = np.kron(reference, np.ones((2, 2), dtype=np.float32))
    scaled = compare_hole_maps(upsampled, reference)
    assert scaled["hole_area_ks"] == 0.0
    assert scaled["holes_per_megapixel_ratio"] == pytest.approx(0.25)
    assert scaled["missing_iou"] is None
    # Two maps with one hole each: 4 px and 6 px overlapping in 1 px (union 9 px).
    a = np.ones((6, 6), dtype=np.float32)
    b = a.copy()
    a[1:3, 1:3] = 0.0
    b[2:4, 2:5] = 0.0
    result = compare_hole_maps(a, b)
    assert result["missing_iou"] == pytest.approx(1 / 9)
    assert result["hole_area_ks"] == 1.0  # every missing pixel's hole is 4 px vs 6 px
    assert result["valid_fraction_difference"] == pytest.approx(2 / 36)


# --------------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------------

def test_invalid_input_gets_a_clear_error() -> None:
    emulator = build_emulator("felzenszwalb")
    rgb = np.zeros((8, 10, 3), dtype=np.uint8)
    depth = np.ones((8, 10), dtype=np.float32)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"rgb is 8x10 but depth is 8x9.*nearest"):
        emulator(rgb, depth[:, :9], rng)
    bad = depth.copy()
    bad[0, 0] = np.nan
    bad[1, 1] = np.inf
    with pytest.raises(ValueError, match=r"depth has 2 non-finite values.*store missing depth as 0"):
        emulator(rgb, bad, rng)
    with pytest.raises(ValueError, match=r"negative"):
        emulator(rgb, -depth, rng)
    with pytest.raises(ValueError, match=r"depth must be an HxW float32.*float64"):
        emulator(rgb, depth.astype(np.float64), rng)
    with pytest.raises(ValueError, match=r"depth must be an HxW float32.*\(8, 10, 1\)"):
        emulator(rgb, depth[..., None], rng)
    with pytest.raises(ValueError, match=r"rgb must be an HxWx3 uint8.*\(8, 10, 4\)"):
        emulator(np.zeros((8, 10, 4), dtype=np.uint8), depth, rng)
    with pytest.raises(ValueError, match=r"rgb must be an HxWx3 uint8.*float32.*\* 255"):
        emulator(rgb.astype(np.float32), depth, rng)
    with pytest.raises(ValueError, match=r"rng must be a numpy.random.Generator"):
        emulator(rgb, depth, 0)


def test_invalid_configuration_gets_a_clear_error() -> None:
    with pytest.raises(ValueError, match=r"unknown sensor emulator 'felzen'.*'felzenszwalb'.*'none'"):
        build_emulator("felzen")
    with pytest.raises(ValueError, match=r"unknown argument\(s\) \['threshold'\].*'area_threshold'"):
        build_emulator("felzenszwalb", threshold=0.1)
    with pytest.raises(ValueError, match=r"area_threshold must lie in \[0.0, 1.0\]"):
        build_emulator("felzenszwalb", area_threshold=2.0)
    with pytest.raises(ValueError, match=r"rate must lie in .*low <= high"):
        UniformSpatter((0.3, 0.1))
    with pytest.raises(ValueError, match=r"min_size must be an integer >= 1"):
        FelzenszwalbSegmenter(min_size=0)
    with pytest.raises(ValueError, match=r"num_points must be a non-negative integer"):
        UniformPointSampling(-1)
    with pytest.raises(ValueError, match=r"seeded_rng: index must be a non-negative integer"):
        seeded_rng(0, -1)
    with pytest.raises(ValueError, match=r"max_bytes must be a non-negative integer"):
        SegmentationCache(max_bytes=-5)
    with pytest.raises(ValueError, match=r"EmulateSensor: emulator must be an emulator callable"):
        EmulateSensor("felzenszwalb")
    with pytest.raises(ValueError, match=r"depth must be an HxW float"):
        hole_statistics(np.ones((2, 2, 2), dtype=np.float32))
    with pytest.raises(ValueError, match=r"connectivity must be 1"):
        hole_statistics(np.ones((2, 2), dtype=np.float32), connectivity=3)
