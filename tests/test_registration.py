"""register_depth against a ray-cast scene (a wall and a box) and planes at sub-pixel shifts; the resizing helpers."""
from __future__ import annotations

import numpy as np

from dmzoo.data import register_depth
from dmzoo.data.registration import scale_intrinsics, resize_depth_nearest

WALL_Z = 3.0
BOX_MIN, BOX_MAX = np.array([-0.35, -0.3, 1.5]), np.array([0.25, 0.3, 1.8])


def camera(fx: float, size: tuple[int, int]) -> np.ndarray:
    height, width = size
    return np.array([[fx, 0.0, (width - 1) / 2], [0.0, fx, (height - 1) / 2], [0.0, 0.0, 1.0]])


def render(K: np.ndarray, camera_from_world: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Ray-cast depth (along the optical axis) of the wall z = WALL_Z and the box, world frame."""
    height, width = size
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays_camera = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    world_from_camera = np.linalg.inv(camera_from_world)
    rays = rays_camera @ world_from_camera[:3, :3].T
    origin = world_from_camera[:3, 3]
    t_wall = (WALL_Z - origin[2]) / rays[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (BOX_MIN - origin) / rays, (BOX_MAX - origin) / rays
    t_near = np.minimum(t1, t2).max(-1)
    t_far = np.maximum(t1, t2).min(-1)
    hits_box = (t_near <= t_far) & (t_near > 0)
    t = np.where(hits_box, np.minimum(t_near, t_wall), t_wall)
    return (t * rays_camera[..., 2]).astype(np.float32)  # ray z in the camera frame is t * 1


def rotation_y(degrees: float) -> np.ndarray:
    angle = np.deg2rad(degrees)
    return np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])


def test_registered_depth_matches_the_colour_rendering_and_leaves_occlusions_empty():
    depth_size, color_size = (120, 160), (90, 120)
    K_depth, K_color = camera(150.0, depth_size), camera(100.0, color_size)
    color_from_world = np.eye(4)
    color_from_world[:3, :3] = rotation_y(3.0)
    color_from_world[:3, 3] = [-0.25, 0.0, 0.0]  # the colour camera sits 25 cm right of the depth camera
    depth_map = render(K_depth, np.eye(4), depth_size)
    expected = render(K_color, color_from_world, color_size)

    registered = register_depth(depth_map, K_depth, K_color, color_from_world, color_size)

    # Which colour pixels the depth camera sees: their surface point projects into the depth
    # rendering at the same distance.
    v, u = np.mgrid[0:color_size[0], 0:color_size[1]]
    points = np.stack([(u - K_color[0, 2]) * expected / K_color[0, 0],
                       (v - K_color[1, 2]) * expected / K_color[1, 1], expected], -1)
    world = (points - color_from_world[:3, 3]) @ color_from_world[:3, :3]
    du = np.rint(K_depth[0, 0] * world[..., 0] / world[..., 2] + K_depth[0, 2]).astype(int)
    dv = np.rint(K_depth[1, 1] * world[..., 1] / world[..., 2] + K_depth[1, 2]).astype(int)
    inside = (du >= 0) & (du < depth_size[1]) & (dv >= 0) & (dv < depth_size[0])
    seen_depth = np.where(inside, depth_map[dv.clip(0, depth_size[0] - 1), du.clip(0, depth_size[1] - 1)], 0)
    visible = inside & (np.abs(seen_depth - world[..., 2]) < 0.02)
    occluded = inside & (seen_depth < world[..., 2] - 0.2)
    # Pixels next to a depth edge of the colour rendering are ambiguous after rounding.
    edge = np.zeros(color_size, bool)
    for axis in (0, 1):
        jump = np.abs(np.diff(expected, axis=axis)) > 0.1
        pad = [(0, 0), (0, 0)]
        pad[axis] = (1, 0)
        edge |= np.pad(jump, pad)
        pad[axis] = (0, 1)
        edge |= np.pad(jump, pad)
    assert occluded.sum() > 100 and visible.sum() > 5000  # the scene has a real shadow behind the box

    filled = registered > 0
    assert filled[visible & ~edge].all()  # the rotated wall and box, without cracks
    error = np.abs(registered - expected)[filled & visible & ~edge]
    assert error.max() < 0.02
    assert not filled[occluded & ~edge].any()
    # No blend of box (<= 1.9 m) and wall (>= 2.8 m) anywhere, edges included.
    assert not ((registered > 1.95) & (registered < 2.75)).any()


def test_identity_registration_returns_the_depth_itself():
    depth = np.zeros((6, 8), np.float32)
    depth[2, 3], depth[4, 6] = 1.25, 2.5
    K = camera(10.0, (6, 8))
    assert np.array_equal(register_depth(depth, K, K, np.eye(4), (6, 8)), depth)


def test_nearest_resizing_copies_values_and_keeps_holes():
    depth = np.array([[1.0, 0.0], [2.0, 3.0]], np.float32)
    up = resize_depth_nearest(depth, (4, 6))
    assert np.array_equal(up, np.repeat(np.repeat(depth, 2, 0), 3, 1))


def test_scaled_intrinsics_follow_pixel_areas():
    K = np.array([[1440.0, 0, 959.5], [0, 1440.0, 719.5], [0, 0, 1]])
    small = scale_intrinsics(K, (1440, 1920), (192, 256))
    assert np.allclose(small, [[192.0, 0, 127.5], [0, 192.0, 95.5], [0, 0, 1]])


def plane_seen_from_a_shifted_camera(shift_m: tuple[float, float], upsample: int = 1, size=(24, 32), fx=100.0,
                                     z=2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A plane ``z`` metres away, registered into a colour camera translated by ``shift_m`` (x, y metres).

    Returns the registered map, which colour pixels the depth camera sees (their centre's ray
    meets the plane inside the depth image) and which lie within 1e-6 px of that band's edge.
    """
    K_depth = camera(fx, size)
    color_size = (size[0] * upsample, size[1] * upsample)
    K_color = scale_intrinsics(K_depth, size, color_size)
    T = np.eye(4)
    T[:2, 3] = [-shift_m[0], -shift_m[1]]  # the colour camera sits shift_m right of / below the depth camera
    registered = register_depth(np.full(size, z, np.float32), K_depth, K_color, T, color_size)
    v, u = np.mgrid[0:color_size[0], 0:color_size[1]].astype(np.float64)
    du = K_depth[0, 0] * ((u - K_color[0, 2]) / K_color[0, 0] * z + shift_m[0]) / z + K_depth[0, 2]
    dv = K_depth[1, 1] * ((v - K_color[1, 2]) / K_color[1, 1] * z + shift_m[1]) / z + K_depth[1, 2]
    seen = (du >= -0.5) & (du < size[1] - 0.5) & (dv >= -0.5) & (dv < size[0] - 0.5)
    boundary = np.zeros_like(seen)
    for position, extent in ((du, size[1]), (dv, size[0])):
        boundary |= (np.abs(position + 0.5) < 1e-6) | (np.abs(position - (extent - 0.5)) < 1e-6)
    return registered, seen, boundary


def test_a_plane_from_a_shifted_camera_has_no_cracks():
    # fx 100 at 2 m: 5 cm is 2.5 px, which rounding half to even filled every other column of.
    registered, _, _ = plane_seen_from_a_shifted_camera((0.05, 0.0))
    assert (registered[:, :-3] == np.float32(2.0)).all() and (registered[:, -3:] == 0).all()
    for shift in [(0.05, 0.0), (0.01, 0.0), (0.005, 0.0), (0.007, 0.003), (0.0, 0.05), (0.031, 0.013)]:
        registered, seen, boundary = plane_seen_from_a_shifted_camera(shift)
        assert np.array_equal(registered[~boundary] > 0, seen[~boundary]), shift
        assert np.all(registered[registered > 0] == np.float32(2.0))


def test_a_plane_fills_a_two_times_finer_colour_grid():
    for shift in [(0.05, 0.0), (0.013, 0.021)]:
        registered, seen, boundary = plane_seen_from_a_shifted_camera(shift, upsample=2)
        assert registered.shape == (48, 64)
        assert np.array_equal(registered[~boundary] > 0, seen[~boundary]), shift
        assert seen.sum() > 0.8 * seen.size


def test_a_depth_discontinuity_keeps_foreground_and_background_apart():
    size, fx = (40, 48), 60.0
    K = camera(fx, size)
    depth = np.full(size, 3.0, np.float32)
    depth[12:28, 16:32] = 1.0  # a square 1 m away in front of a wall at 3 m
    for shift in (0.02, 0.05, 0.083):
        T = np.eye(4)
        T[0, 3] = -shift
        registered = register_depth(depth, K, K, T, size)
        assert set(np.unique(registered)) <= {0.0, 1.0, 3.0}
        # The square moves fx * shift / 1 m px left, the wall fx * shift / 3 m: where the colour
        # camera sees the wall that the square hides from the depth camera, there is nothing.
        v, u = np.mgrid[0:size[0], 0:size[1]]
        near_u, far_u = u + fx * shift / 1.0, u + fx * shift / 3.0  # depth-image column each surface comes from
        on_square = (v >= 11.5) & (v < 27.5) & (near_u >= 15.5) & (near_u < 31.5)
        # the wall behind the square, for the depth camera
        wall_hidden = (v >= 11.5) & (v < 27.5) & (far_u >= 15.5) & (far_u < 31.5)
        wall_seen = ~on_square & (far_u < size[1] - 0.5) & ~wall_hidden
        assert np.all(registered[on_square] == 1.0), shift
        assert np.all(registered[wall_seen] == 3.0), shift
        assert np.all(registered[~on_square & ~wall_seen & (far_u < size[1] - 0.5)] == 0.0), shift


def test_register_color_samples_where_each_depth_pixel_lands_and_puts_missing_ones_at_the_median_depth():
    from dmzoo.data.registration import register_color

    K = np.array([[100.0, 0, 15.5], [0, 100.0, 11.5], [0, 0, 1]])
    rgb = np.zeros((24, 32, 3), np.uint8)
    rgb[..., 0] = np.arange(32, dtype=np.uint8)[None, :] * 4
    rgb[..., 1] = np.arange(24, dtype=np.uint8)[:, None] * 4
    assert np.array_equal(register_color(rgb, np.full((24, 32), 2.0), K, K, np.eye(4)), rgb)
    # The colour camera 0.1 m to the left of the depth camera sees a wall at 2 m 5 pixels to the right.
    T = np.eye(4)
    T[0, 3] = 0.1
    depth = np.full((24, 32), 2.0)
    depth[3, 4] = 0.0  # no reading: placed at the median (2 m), so it gets the same shift
    depth[5, 6] = 1.0  # nearer: 10 pixels
    got = register_color(rgb, depth, K, K, T)
    shifted = rgb[:, 5:].copy()
    shifted[5, 6] = rgb[5, 16]
    assert np.array_equal(got[:, :27], shifted)
    assert np.array_equal(got[5, 6], rgb[5, 16]) and np.array_equal(got[3, 4], rgb[3, 9])
    assert not got[:, 27:].any()  # landed right of the colour image: black
    no_reading = register_color(rgb, np.zeros((24, 32)), K, K, T)  # at infinity: only the rotation counts
    assert np.array_equal(no_reading, rgb)


def test_register_depth_in_runs_of_splats_gives_the_same_map(monkeypatch):
    from dmzoo.data import registration

    rng = np.random.default_rng(3)
    depth = np.where(rng.random((30, 40)) < 0.2, 0, rng.uniform(0.5, 4.0, (30, 40))).astype(np.float32)
    K_depth, K_color = camera(40.0, (30, 40)), camera(90.0, (60, 80))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rotation_y(4.0), [0.05, 0.0, 0.01]
    whole = register_depth(depth, K_depth, K_color, T, (60, 80))
    monkeypatch.setattr(registration, "SPLAT_CHUNK", 7)
    np.testing.assert_array_equal(register_depth(depth, K_depth, K_color, T, (60, 80)), whole)
    assert (whole > 0).mean() > 0.5


def test_lens_projections_replace_the_pinhole_and_overwide_footprints_are_left_out():
    from dmzoo.data.registration import MAX_LENS_SPLAT, PixelRays

    K = camera(20.0, (10, 12))
    rows, cols = np.mgrid[0:10, 0:12].astype(np.float64)
    corner_rows, corner_cols = np.mgrid[0:11, 0:13].astype(np.float64) - 0.5
    rays = PixelRays(np.stack([(cols - K[0, 2]) / 20, (rows - K[1, 2]) / 20]),
                     np.stack([(corner_cols - K[0, 2]) / 20, (corner_rows - K[1, 2]) / 20]))
    depth = np.full((10, 12), 2.0, np.float32)

    def scaled(factor):  # a "lens" that magnifies by factor about the image centre
        return lambda points: (factor * 20 * points[0] / points[2] + 60, factor * 20 * points[1] / points[2] + 50)

    pinhole = register_depth(depth, K, camera(20.0, (10, 12)), np.eye(4), (10, 12))
    np.testing.assert_array_equal(register_depth(depth, K, K, np.eye(4), (10, 12), rays=rays), pinhole)
    wide = register_depth(depth, K, K, np.eye(4), (101, 121), rays=rays, project=scaled(MAX_LENS_SPLAT / 2))
    assert (wide == 2.0).all()  # 32-pixel footprints tile the whole colour grid
    too_wide = register_depth(depth, K, K, np.eye(4), (101, 121), rays=rays, project=scaled(MAX_LENS_SPLAT * 1.5))
    assert not too_wide.any()
