import json
import math
import warnings

import numpy as np
import pytest
import torch
from PIL import Image

from kgs4d.camera import opengl_c2w_to_viewmat
from kgs4d.data import DNERF_BOUNDS, frame_pixels, frame_rgb, load_dnerf
from tests.data.dataset_writers import FOV, write_dnerf, write_ply


def test_splits_times_and_unpadded_names(tmp_path):
    root = write_dnerf(tmp_path / "scene", sizes=(3, 2, 1))
    scene = load_dnerf(root)
    assert (len(scene.train), len(scene.val), len(scene.test)) == (3, 2, 1)
    assert scene.train[0].image_path == root / "train" / "r_0.png"
    assert [f.time for f in scene.train] == [0.0, 0.5, 1.0]
    assert all((f.width, f.height, f.camera_id) == (8, 6, 0) for f in scene.train)
    assert scene.background == "white" and scene.points is None
    torch.testing.assert_close(scene.bounds[0], torch.tensor(DNERF_BOUNDS[0]))
    torch.testing.assert_close(scene.bounds[1], torch.tensor(DNERF_BOUNDS[1]))


def test_cameras_follow_blender_conventions(tmp_path):
    root = write_dnerf(tmp_path / "scene")
    scene = load_dnerf(root)
    meta = json.loads((root / "transforms_train.json").read_text())
    focal = 0.5 * 8 / math.tan(0.5 * FOV)
    expected_K = torch.tensor([[focal, 0.0, 4.0], [0.0, focal, 3.0], [0.0, 0.0, 1.0]])
    for frame, entry in zip(scene.train, meta["frames"], strict=True):
        torch.testing.assert_close(frame.K, expected_K)
        c2w = torch.tensor(entry["transform_matrix"], dtype=torch.float64)
        torch.testing.assert_close(frame.viewmat, opengl_c2w_to_viewmat(c2w).float())
        # The cameras look at the origin: it projects to the image centre, in front of the camera.
        cam = frame.camera()
        uv = cam.project(torch.zeros(1, 3))
        torch.testing.assert_close(uv, torch.tensor([[4.0, 3.0]]), atol=1e-4, rtol=0)
        assert frame.viewmat[2, 3] > 0


def test_cache_and_lazy_read_the_same_pixels(tmp_path):
    root = write_dnerf(tmp_path / "scene")
    cached, lazy = load_dnerf(root, cache=True), load_dnerf(root, cache=False)
    for a, b in zip(cached.test, lazy.test, strict=True):
        assert b.image is None and a.image is not None and a.image.dtype == np.uint8
        expected = np.asarray(Image.open(a.image_path))
        np.testing.assert_array_equal(a.image, expected)
        np.testing.assert_array_equal(frame_pixels(b), expected)


def test_background_composites_transparent_pixels(tmp_path):
    scene = load_dnerf(write_dnerf(tmp_path / "scene"), background="black")
    assert scene.background == "black"
    frame = scene.train[0]
    white = frame_rgb(frame, torch.ones(3))
    black = frame_rgb(frame, torch.zeros(3))
    alpha = torch.from_numpy(frame.image[..., 3:].astype(np.float32) / 255.0)
    torch.testing.assert_close(white - black, (1.0 - alpha).expand(-1, -1, 3))
    assert (white[: 6 // 3] == 1.0).all()  # the transparent rows


def test_downscale_resizes_images_and_intrinsics(tmp_path):
    root = write_dnerf(tmp_path / "scene", width=16, height=12)
    full, half = load_dnerf(root), load_dnerf(root, downscale=2)
    for a, b in zip(full.train, half.train, strict=True):
        assert (b.width, b.height) == (8, 6) and b.image.shape == (6, 8, 4)
        expected = np.asarray(Image.open(a.image_path).resize((8, 6), Image.Resampling.LANCZOS))
        np.testing.assert_array_equal(b.image, expected)
        torch.testing.assert_close(b.K[:2], a.K[:2] / 2)
        # A world point lands at half its full-resolution coordinates (half-pixel convention).
        point = torch.tensor([[0.3, -0.2, 0.1]])
        torch.testing.assert_close(b.camera().project(point), a.camera().project(point) / 2)
    lazy = load_dnerf(root, downscale=2, cache=False)
    np.testing.assert_array_equal(frame_pixels(lazy.train[1]), half.train[1].image)


def test_points3d_ply_and_stray_transforms_json(tmp_path):
    root = write_dnerf(tmp_path / "scene", padded=True)
    points = np.array([[0.0, 0.5, -1.0], [1.0, 1.0, 1.0]])
    write_ply(root / "points3d.ply", points, np.array([[255, 0, 0], [0, 128, 255]]), binary=True, float_colors=False)
    (root / "train" / "transforms.json").write_text('{"frames": [{"file_path": "/home/someone/r_000"}]}')
    scene = load_dnerf(root, bounds=((-2, -2, -2), (2, 2, 2)))
    assert scene.train[0].image_path == root / "train" / "r_000.png"
    assert scene.points is not None
    torch.testing.assert_close(scene.points.points, torch.tensor(points, dtype=torch.float32))
    assert scene.bounds[1].tolist() == [2.0, 2.0, 2.0]
    assert load_dnerf(root, load_points=False).points is None


def test_missing_val_and_test_files_give_empty_splits(tmp_path):
    root = write_dnerf(tmp_path / "scene")
    (root / "transforms_val.json").unlink()
    scene = load_dnerf(root)
    assert len(scene.val) == 0 and len(scene.test) == 2


@pytest.mark.parametrize("bad", [0, 10, 1.5, True])
def test_bad_downscale_is_rejected(tmp_path, bad):
    root = write_dnerf(tmp_path / "scene")
    with pytest.raises(ValueError, match="downscale"):
        load_dnerf(root, downscale=bad)


def test_downscale_of_odd_sizes_scales_K_by_the_size_ratio(tmp_path):
    root = write_dnerf(tmp_path / "scene", width=9, height=7)
    full, half = load_dnerf(root), load_dnerf(root, downscale=2)
    frame = half.train[0]
    assert (frame.width, frame.height) == (4, 3) and frame.image.shape == (3, 4, 4)
    torch.testing.assert_close(frame.K[0], full.train[0].K[0] * 4 / 9)
    torch.testing.assert_close(frame.K[1], full.train[0].K[1] * 3 / 7)
    assert frame.K[0, 2].item() == pytest.approx(2.0) and frame.K[1, 2].item() == pytest.approx(1.5)  # centres


def _random_start_ply(path, *, float_colors: bool):
    """What 3D-GS / D3DGS readNerfSyntheticInfo write: uniform in [-1.3, 1.3]^3, colours SH2RGB(U(0, 1/255))."""
    rng = np.random.default_rng(0)
    colors = rng.random((500, 3)) / 255.0 * 0.28209479177387814 + 0.5
    points = rng.random((500, 3)) * 2.6 - 1.3
    write_ply(path, points, colors if float_colors else colors * 255, binary=True, float_colors=float_colors)


@pytest.mark.parametrize("float_colors", [False, True])
def test_points3d_ply_of_3dgs_random_start_is_ignored(tmp_path, float_colors):
    root = write_dnerf(tmp_path / "scene")
    _random_start_ply(root / "points3d.ply", float_colors=float_colors)
    with pytest.warns(UserWarning, match=r"points3d.ply: ignored, it holds the random grey points 3D-GS"):
        assert load_dnerf(root).points is None


def test_points3d_ply_without_colours_is_kept(tmp_path):
    root = write_dnerf(tmp_path / "scene")
    header = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
    (root / "points3d.ply").write_text(header + "end_header\n0 0 0\n1 0.5 -1\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        points = load_dnerf(root).points
    assert points is not None and len(points.points) == 2
