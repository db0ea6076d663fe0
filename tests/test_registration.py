"""register_depth against a ray-cast scene (a wall and a box), and the resolution helpers."""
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
    assert filled[visible & ~edge].mean() > 0.97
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
