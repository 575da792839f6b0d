import math

import pytest
import torch
from kornia.core.exceptions import BaseError
from kornia.geometry import create_meshgrid
from kornia.geometry.camera import PinholeCamera

from kgs4d.camera import from_pinhole_camera, opengl_c2w_to_viewmat, pixel_centers, to_pinhole_camera


def test_pixel_centers_are_half_pixel_shifted_kornia_grid():
    centres = pixel_centers(3, 5, dtype=torch.float64)
    grid = create_meshgrid(3, 5, normalized_coordinates=False, dtype=torch.float64)[0]
    assert centres.shape == (3, 5, 2)
    torch.testing.assert_close(centres - grid, torch.full_like(grid, 0.5))
    assert centres[0, 0].tolist() == [0.5, 0.5]
    assert centres[2, 4].tolist() == [4.5, 2.5]


def test_principal_point_ray_hits_image_centre():
    # A camera with cx = W / 2 sees its optical axis at the centre of the image, between the middle pixels.
    width, height = 4, 6
    K = torch.tensor([[[10.0, 0.0, width / 2], [0.0, 10.0, height / 2], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    cam = to_pinhole_camera(torch.eye(4, dtype=torch.float64)[None], K, width, height)
    uv = cam.project(torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64))
    centres = pixel_centers(height, width, dtype=torch.float64)
    torch.testing.assert_close(uv[0], centres.reshape(-1, 2).mean(0))


def test_pinhole_camera_round_trip():
    viewmats = torch.eye(4).repeat(2, 1, 1)
    viewmats[1, :3, 3] = torch.tensor([0.1, -0.2, 3.0])
    Ks = torch.tensor([[100.0, 0.0, 32.0], [0.0, 110.0, 24.0], [0.0, 0.0, 1.0]]).repeat(2, 1, 1)
    v, k, w, h = from_pinhole_camera(to_pinhole_camera(viewmats, Ks, 64, 48))
    torch.testing.assert_close(v, viewmats)
    torch.testing.assert_close(k, Ks)
    assert (w, h) == (64, 48)


def test_pinhole_cameras_of_different_sizes_raise():
    eye = torch.eye(4).repeat(2, 1, 1)
    cam = PinholeCamera(eye, eye, torch.tensor([12.0, 24.0]), torch.tensor([16.0, 32.0]))  # heights, widths
    with pytest.raises(BaseError, match=r"one image size, got \(width, height\) \[\(16, 12\), \(32, 24\)\]"):
        from_pinhole_camera(cam)
    same = PinholeCamera(eye, eye, torch.tensor([12.0, 12.0]), torch.tensor([16.0, 16.0]))
    assert from_pinhole_camera(same)[2:] == (16, 12)


def test_opengl_c2w_flip():
    # A Blender camera at z = 4 looking at the origin (along -z): the origin lies at +z = 4 in OpenCV camera axes.
    c2w = torch.eye(4, dtype=torch.float64)
    c2w[2, 3] = 4.0
    viewmat = opengl_c2w_to_viewmat(c2w)
    origin = viewmat @ torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close(origin[:3], torch.tensor([0.0, 0.0, 4.0], dtype=torch.float64))
    up = viewmat @ torch.tensor([0.0, 1.0, 0.0, 1.0], dtype=torch.float64)
    assert up[1] < 0  # world up is image up, i.e. negative y in OpenCV axes
    assert math.isclose(float(torch.linalg.det(viewmat[:3, :3])), 1.0)
