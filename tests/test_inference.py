"""dmzoo.complete on numpy arrays and the folder prediction's files, read back."""
import numpy as np
import pytest
import torch
from PIL import Image

from dmzoo import DepthCompletionSystem
from dmzoo.inference import Intrinsics, complete, predict_folder
from dmzoo.reference import ModelReferenceError


@pytest.fixture(scope="module")
def module():
    torch.manual_seed(0)
    return DepthCompletionSystem(model="lrn_b0").eval()


def frame(seed, height=40, width=56):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    depth = (rng.uniform(0.5, 4.0, (height, width)) * (rng.random((height, width)) < 0.4)).astype(np.float32)
    return rgb, depth


def test_complete_matches_the_module_on_tensors(module):
    rgb, depth = frame(0)
    out = complete(rgb, depth, module)
    reference = module.model(torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255,
                             torch.from_numpy(depth)[None, None]).exp()[0, 0].detach().numpy()
    assert out.shape == depth.shape and out.dtype == np.float32
    np.testing.assert_allclose(out, reference, rtol=1e-5)


def test_complete_takes_a_pretrained_tag(planted_cache):
    rgb, depth = frame(1, 24, 32)
    reference = DepthCompletionSystem(model="dm_lrn_b0", init_weights=str(planted_cache)).eval()
    np.testing.assert_array_equal(complete(rgb, depth, "dm_lrn_b0.mp3d"), complete(rgb, depth, reference))
    with pytest.raises(ModelReferenceError) as refused:
        complete(rgb, depth, "dm_lrn_b9.mp3d")
    assert str(refused.value) == ("unknown model 'dm_lrn_b9.mp3d'; did you mean 'dm_lrn_b4.mp3d'? (dmzoo models "
                                  "lists the names, dmzoo models --pretrained the tags)")


def test_complete_rejects_bad_arrays(module):
    rgb, depth = frame(0)
    with pytest.raises(ValueError, match="rgb must be an H x W x 3 uint8"):
        complete(rgb.astype(np.float32), depth, module)
    with pytest.raises(ValueError, match="depth is"):
        complete(rgb, depth[:-1], module)
    bad = depth.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="1 NaN/inf values"):
        complete(rgb, bad, module)
    with pytest.raises(ValueError, match="does not exist"):
        complete(rgb, depth, "no_such.ckpt")


def read_ply(path):
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    count = int(header.split("element vertex ")[1].split()[0])
    vertex = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    assert "format binary_little_endian 1.0" in header
    return np.frombuffer(data[end:], vertex, count=count)


def test_predict_folder_writes_documented_files_and_lists_missing_pairs(tmp_path, module):
    root = tmp_path / "input"
    (root / "rgb" / "seq").mkdir(parents=True)
    (root / "depth" / "seq").mkdir(parents=True)
    frames = {}
    for i, stem in enumerate(["a", "seq/b"]):
        rgb, depth = frame(i + 1)
        Image.fromarray(rgb).save(root / "rgb" / f"{stem}.png")
        Image.fromarray(np.rint(depth * 1000).astype(np.uint16)).save(root / "depth" / f"{stem}.png")
        frames[stem] = (rgb, np.rint(depth * 1000).astype(np.float32) / 1000)
    Image.fromarray(frame(9)[0]).save(root / "rgb" / "lonely.png")  # no depth
    np.save(root / "depth" / "orphan.npy", np.ones((40, 56), np.float32))  # no colour
    camera = Intrinsics(fx=50.0, fy=52.0, cx=27.5, cy=19.5)
    report = predict_folder(module, root, tmp_path / "out", intrinsics=(50.0, 52.0, 27.5, 19.5))
    assert report.written == ["a", "seq/b"] and not report.failed and not report.without_ply
    assert report.missing == [
        f"{root / 'rgb' / 'lonely.png'}: colour image has no depth map {root / 'depth' / 'lonely'}.(png|tif|tiff|npy)",
        f"{root / 'depth' / 'orphan.npy'}: depth map has no colour image {root / 'rgb' / 'orphan'}.(jpg|jpeg|png)"]
    for stem, (rgb, depth) in frames.items():
        expected = complete(rgb, depth, module)
        png = np.asarray(Image.open(tmp_path / "out" / f"{stem}_depth.png"))
        assert png.dtype == np.uint16
        np.testing.assert_array_equal(png, np.rint(expected * 1000).astype(np.uint16))  # millimetres
        colour = np.asarray(Image.open(tmp_path / "out" / f"{stem}_color.png"))
        assert colour.shape == (40, 56, 3) and colour.dtype == np.uint8
        near, far = np.unravel_index(expected.argmin(), expected.shape), np.unravel_index(expected.argmax(), expected.shape)
        assert not np.array_equal(colour[near], colour[far])
        cloud = read_ply(tmp_path / "out" / f"{stem}.ply")
        assert cloud.size == expected.size
        v, u = 7, 11  # vertices are in row-major pixel order
        point = cloud[v * 56 + u]
        z = expected[v, u]
        np.testing.assert_allclose([point["x"], point["y"], point["z"]],
                                   [(u - camera.cx) * z / camera.fx, (v - camera.cy) * z / camera.fy, z], rtol=1e-5)
        assert (point["red"], point["green"], point["blue"]) == tuple(rgb[v, u])


def test_intrinsics_from_matrix_and_bad_values():
    matrix = np.array([[500.0, 0, 320], [0, 510.0, 240], [0, 0, 1]])
    assert Intrinsics.from_any(matrix) == Intrinsics(500.0, 510.0, 320.0, 240.0)
    with pytest.raises(ValueError, match="fx and fy must be positive"):
        Intrinsics(0.0, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"\(fx, fy, cx, cy\) or a 3x3"):
        Intrinsics.from_any([1.0, 2.0])


def test_predict_checks_each_frame_once(tmp_path, module, monkeypatch):
    import dmzoo.inference as inference
    from fixtures import datasets

    datasets.write_rgbd_folder(tmp_path / "frames", count=2)
    checked = []
    plausible = inference.check_depth_plausible
    monkeypatch.setattr(inference, "check_depth_plausible",
                        lambda depth, source, depth_range: checked.append(source) or plausible(depth, source, depth_range))
    report = predict_folder(module, tmp_path / "frames", tmp_path / "out")
    # The reader checked the files; the depth's units once per frame, and not again on the way to the network.
    assert report.written == ["frame_0000", "frame_0001"] and checked == ["frame_0000", "frame_0001"]
