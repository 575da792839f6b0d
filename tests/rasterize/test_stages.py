from __future__ import annotations

import math

import torch

import kgs4d.rasterize as R
from kgs4d.camera import to_pinhole_camera
from kgs4d.rasterize import (
    fully_fused_projection,
    isect_offset_encode,
    isect_tiles,
    quat_scale_to_covar_preci,
    rasterization,
    rasterize_pinhole,
    spherical_harmonics,
)

from .conftest import random_scene
from .reference import rotation


def test_api_surface():
    assert R.__all__ == sorted(R.__all__)
    for name in R.__all__:
        assert getattr(R, name) is not None
    assert {"rasterization", "rasterize_to_pixels", "isect_tiles", "RasterizeFn"} <= set(R.__all__)


def test_covariance_is_r_s_st_rt(dtype):
    g = torch.Generator().manual_seed(0)
    quats = torch.randn(50, 4, generator=g, dtype=dtype) * 3.0  # not normalised
    scales = torch.rand(50, 3, generator=g, dtype=dtype) + 0.1
    covars, precis = quat_scale_to_covar_preci(quats, scales, compute_preci=True)
    rot = rotation(quats)
    expected = rot @ torch.diag_embed(scales**2) @ rot.transpose(-1, -2)
    tol = dict(rtol=1e-5, atol=1e-6) if dtype == torch.float32 else {}
    torch.testing.assert_close(covars, expected, **tol)
    eye = torch.eye(3, dtype=dtype).expand(50, 3, 3)
    torch.testing.assert_close(precis @ covars, eye, atol=1e-4 if dtype == torch.float32 else 1e-10, rtol=0)
    triu, _ = quat_scale_to_covar_preci(quats, scales, triu=True)
    torch.testing.assert_close(triu[:, [0, 1, 2, 3, 4, 5]], covars[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]])


def test_projection_means2d_match_kornia_pinhole():
    s = random_scene(1, n=40, c=3)
    covars, _ = quat_scale_to_covar_preci(s["quats"], s["scales"])
    radii, means2d, depths, conics, _ = fully_fused_projection(s["means"], covars, s["viewmats"], s["Ks"], 23, 19)
    cam = to_pinhole_camera(s["viewmats"], s["Ks"], 23, 19)
    uv = cam.project(s["means"][None].expand(3, -1, -1))
    torch.testing.assert_close(means2d, uv)
    cam_z = (s["means"] @ s["viewmats"][:, :3, :3].transpose(-1, -2) + s["viewmats"][:, None, :3, 3])[..., 2]
    torch.testing.assert_close(depths, cam_z)
    assert radii.dtype == torch.int32 and radii.shape == (3, 40, 2)


def test_radii_are_3d_gs_3_sigma_or_gsplat_15_opacity_aware_boxes():
    # One Gaussian at the optical axis, depth 2, scales (0.1, 0.05, 0.1), fx = fy = 100: 2D variances
    # (100 * 0.1 / 2)^2 + 0.3 = 25.3 and 6.55. gsplat 1.5's rule (ProjectionEWA3DGSFused.cu): extend =
    # min(3.33, sqrt(2 ln(255 opacity))), radius = ceil(extend * sqrt(var)), opacity < 1/255 culled.
    means = torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64)
    covars = torch.diag(torch.tensor([0.1, 0.05, 0.1], dtype=torch.float64) ** 2)[None]
    viewmats = torch.eye(4, dtype=torch.float64)[None]
    Ks = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 100.0, 32.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    sigma = torch.tensor([25.3, 6.55], dtype=torch.float64).sqrt()
    radii = fully_fused_projection(means, covars, viewmats, Ks, 64, 64)[0]
    assert radii[0, 0].tolist() == torch.ceil(3.0 * sigma).tolist() == [16, 8]
    for opacity, extend in ((0.9, 3.33), (0.05, math.sqrt(2 * math.log(255 * 0.05)))):
        radii = fully_fused_projection(
            means, covars, viewmats, Ks, 64, 64, opacities=torch.tensor([[opacity]]), radius_mode="opacity"
        )[0]
        assert radii[0, 0].tolist() == torch.ceil(extend * sigma).tolist(), opacity
    assert torch.ceil(3.33 * sigma).tolist() == [17, 9]  # wider than 3 sigma: 3.33 * 5.03 = 16.75
    radii = fully_fused_projection(
        means, covars, viewmats, Ks, 64, 64, opacities=torch.tensor([[0.003]]), radius_mode="opacity"
    )[0]
    assert radii[0, 0].tolist() == [0, 0]  # below 1/255


def test_rasterize_pinhole_matches_viewmats_path():
    s = random_scene(2, n=20, c=2)
    cam = to_pinhole_camera(s["viewmats"], s["Ks"], 23, 19)
    a = rasterize_pinhole(cam, s["means"], s["quats"], s["scales"], s["opacities"], s["colors"])
    b = rasterization(**s, width=23, height=19)
    torch.testing.assert_close(a[0], b[0])
    torch.testing.assert_close(a[1], b[1])


def test_spherical_harmonics_degree0_and_orthonormality():
    g = torch.Generator().manual_seed(0)
    dirs = torch.randn(20000, 3, generator=g, dtype=torch.float64)
    eye = torch.eye(16, dtype=torch.float64)
    basis = torch.stack([spherical_harmonics(3, dirs, eye[i][:, None].expand(20000, 16, 1))[:, 0] for i in range(16)])
    gram = basis @ basis.T * (4 * math.pi / dirs.shape[0])  # Monte Carlo over the sphere: ~identity
    torch.testing.assert_close(gram, eye, atol=0.06, rtol=0)
    torch.testing.assert_close(basis[0], torch.full_like(basis[0], 0.28209479177387814))


def test_tiles_and_offsets_against_brute_force():
    s = random_scene(3, n=30, width=37, height=29)
    covars, _ = quat_scale_to_covar_preci(s["quats"], s["scales"])
    radii, m2d, depths, _, _ = fully_fused_projection(s["means"], covars, s["viewmats"], s["Ks"], 37, 29)
    ts, tw, th = 8, 5, 4
    tpg, ids, flat = isect_tiles(m2d, radii, depths, ts, tw, th)
    offsets = isect_offset_encode(ids, 1, tw, th)
    assert bool((ids[1:] >= ids[:-1]).all()) and ids.numel() == int(tpg.sum())
    ends = torch.cat([offsets.reshape(-1)[1:], torch.tensor([ids.numel()], dtype=torch.int32)])
    for t in range(tw * th):
        got = sorted(flat[offsets.reshape(-1)[t] : ends[t]].tolist())
        tx, ty = t % tw, t // tw
        want = []
        for gi in range(30):
            (x, y), (rx, ry) = m2d[0, gi].tolist(), radii[0, gi].tolist()
            if rx > 0 and ry > 0 and math.floor((x - rx) / ts) <= tx < math.ceil((x + rx) / ts):
                if math.floor((y - ry) / ts) <= ty < math.ceil((y + ry) / ts):
                    want.append(gi)
        assert got == want
        seg = depths[0, flat[offsets.reshape(-1)[t] : ends[t]].long()]
        assert bool((seg[1:] >= seg[:-1]).all())
