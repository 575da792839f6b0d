"""The analytic ray caster against naive references: dense per-ray marching of inside/outside predicates."""

import math

import numpy as np
import pytest
import torch

from kgs4d.data._builtin_motion import _rotation
from kgs4d.data._raycast import Blob, Box, Sphere, cast, render_view, sample_texture

F64 = torch.float64


def _texture(seed: int = 0) -> torch.Tensor:
    return torch.rand(6, 8, 3, generator=torch.Generator().manual_seed(seed), dtype=F64)


def _rays(
    n: int, target: tuple[float, float, float], spread: float, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rays from points on a sphere of radius 3 towards random points around a target."""
    g = torch.Generator().manual_seed(seed)
    origins = torch.randn(n, 3, generator=g, dtype=F64)
    origins = 3 * origins / origins.norm(dim=-1, keepdim=True)
    aims = torch.tensor(target, dtype=F64) + spread * (2 * torch.rand(n, 3, generator=g, dtype=F64) - 1)
    dirs = aims - origins
    return origins, dirs / dirs.norm(dim=-1, keepdim=True)


def _first_inside(inside, origin: np.ndarray, direction: np.ndarray, t_max: float = 6.0, steps: int = 6000) -> float:
    """Reference: the first ray parameter where a point-wise predicate holds, by dense marching (one ray)."""
    ts = np.linspace(0.0, t_max, steps + 1)
    flags = inside(origin[None] + ts[:, None] * direction[None])
    return float(ts[np.argmax(flags)]) if flags.any() else math.inf


def _check_against_reference(hit_depth: torch.Tensor, origins, dirs, inside) -> None:
    step = 6.0 / 6000
    hits = 0
    for depth, o, d in zip(hit_depth.tolist(), origins.numpy(), dirs.numpy(), strict=True):
        ref = _first_inside(inside, o, d)
        if math.isinf(ref):
            assert math.isinf(depth)
        else:
            hits += 1
            assert ref - step - 1e-9 <= depth <= ref + 1e-9
    assert 0 < hits < len(hit_depth)  # both hits and misses are exercised


def test_sphere_matches_dense_march() -> None:
    sphere = Sphere(torch.tensor([0.2, -0.1, 0.3], dtype=F64), 0.5, _texture())
    origins, dirs = _rays(60, (0.2, -0.1, 0.3), 0.8)
    hit = sphere.intersect(origins, dirs)
    center = sphere.center.numpy()
    _check_against_reference(hit.depth, origins, dirs, lambda p: np.linalg.norm(p - center, axis=-1) <= 0.5)


def test_box_matches_dense_march() -> None:
    rotation = torch.tensor(_rotation(np.array([1.0, 2.0, 2.0]) / 3, 0.7), dtype=F64)
    half = torch.tensor([0.5, 0.3, 0.2], dtype=F64)
    box = Box(torch.tensor([0.1, 0.0, -0.2], dtype=F64), rotation, half, [_texture(i) for i in range(6)])
    origins, dirs = _rays(60, (0.1, 0.0, -0.2), 0.8)
    hit = box.intersect(origins, dirs)
    r, c, h = rotation.numpy(), box.center.numpy(), half.numpy()
    _check_against_reference(hit.depth, origins, dirs, lambda p: (np.abs((p - c) @ r) <= h).all(-1))


def test_box_seen_from_inside_is_a_room() -> None:
    box = Box(
        torch.zeros(3, dtype=F64), torch.eye(3, dtype=F64), torch.ones(3, dtype=F64), [_texture(i) for i in range(6)]
    )
    dirs = torch.tensor([[1.0, 0, 0], [0, -1.0, 0], [0.6, 0.0, 0.8]], dtype=F64)
    hit = box.intersect(torch.zeros(3, 3, dtype=F64), dirs)
    torch.testing.assert_close(hit.depth, torch.tensor([1.0, 1.0, 1.25], dtype=F64))


def test_blob_matches_dense_march() -> None:
    blob = Blob(torch.tensor([0.0, 0.2, 0.0], dtype=F64), 0.6, 0.25, 2.5, 3, 0.9, _texture())
    origins, dirs = _rays(60, (0.0, 0.2, 0.0), 1.0, seed=3)
    hit = blob.intersect(origins, dirs)
    _check_against_reference(hit.depth, origins, dirs, lambda p: (blob.implicit(torch.from_numpy(p)) < 0).numpy())


def test_blob_without_waves_is_a_sphere() -> None:
    center = torch.tensor([0.1, 0.0, 0.2], dtype=F64)
    blob = Blob(center, 0.5, 0.0, 2.0, 3, 0.0, _texture())
    sphere = Sphere(center, 0.5, _texture())
    origins, dirs = _rays(200, (0.1, 0.0, 0.2), 0.7)
    a, b = blob.intersect(origins, dirs), sphere.intersect(origins, dirs)
    assert torch.equal(torch.isinf(a.depth), torch.isinf(b.depth))
    finite = torch.isfinite(a.depth)
    torch.testing.assert_close(a.depth[finite], b.depth[finite], atol=1e-5, rtol=0)
    torch.testing.assert_close(a.rgb, b.rgb, atol=1e-3, rtol=0)  # same texture mapping and normals


def test_cast_keeps_the_nearest_hit() -> None:
    near = Sphere(torch.tensor([0.0, 0.0, 1.0], dtype=F64), 0.3, torch.ones(2, 2, 3, dtype=F64))
    far = Sphere(torch.tensor([0.0, 0.0, -1.0], dtype=F64), 0.3, torch.zeros(2, 2, 3, dtype=F64))
    origins = torch.tensor([[0.0, 0.0, 3.0], [0.0, 0.0, -3.0]], dtype=F64)
    dirs = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]], dtype=F64)
    for order in ((near, far), (far, near)):
        hit = cast(order, origins, dirs)
        torch.testing.assert_close(hit.depth, torch.tensor([1.7, 1.7], dtype=F64))
        assert hit.rgb[0].min() > 0 and hit.rgb[1].max() == 0


def test_texture_lookup_hits_texel_centres_and_interpolates() -> None:
    texture = _texture()
    h, w = texture.shape[:2]
    i, j = 2, 5
    uv = torch.tensor([[(j + 0.5) / w, (i + 0.5) / h], [(j + 1) / w, (i + 0.5) / h]], dtype=F64)
    out = sample_texture(texture, uv)
    torch.testing.assert_close(out[0], texture[i, j])
    torch.testing.assert_close(out[1], 0.5 * (texture[i, j] + texture[i, j + 1]))
    wrapped = sample_texture(texture, torch.tensor([[1.0, (i + 0.5) / h]], dtype=F64), wrap_u=True)
    torch.testing.assert_close(wrapped[0], 0.5 * (texture[i, 0] + texture[i, w - 1]))


@pytest.mark.parametrize("supersample", [1, 3])
def test_render_view_alpha_is_coverage(supersample: int) -> None:
    # A large sphere straight ahead: every ray of the central pixels hits, corner rays miss.
    c2w = torch.eye(4, dtype=F64)
    c2w[2, 3] = 4.0
    sphere = Sphere(torch.zeros(3, dtype=F64), 1.0, torch.full((2, 2, 3), 0.5, dtype=F64))
    rgba = render_view([sphere], c2w, (20.0, 20.0, 8.0, 8.0), 16, 16, supersample)
    assert rgba.shape == (16, 16, 4)
    assert rgba[7:9, 7:9, 3].eq(1.0).all() and rgba[0, 0, 3] == 0 and rgba[0, 0, :3].eq(0).all()
    levels = torch.unique(rgba[..., 3] * supersample**2)
    torch.testing.assert_close(levels, levels.round())  # alpha counts covered rays
    assert rgba[..., :3].max() <= 0.5 + 1e-12  # straight colour, never brighter than the albedo
