from __future__ import annotations

import math

import pytest
import torch

from .reference import reference_rasterization

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(params=DEVICES)
def device(request):
    return torch.device(request.param)


@pytest.fixture(params=[torch.float32, torch.float64], ids=["f32", "f64"])
def dtype(request):
    return request.param


def _rot(axis_angle):
    angle = axis_angle.norm()
    k = axis_angle / angle.clamp_min(1e-12)
    kx = torch.tensor([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], dtype=axis_angle.dtype)
    return torch.eye(3, dtype=axis_angle.dtype) + torch.sin(angle) * kx + (1 - torch.cos(angle)) * kx @ kx


def random_scene(
    seed,
    n=24,
    c=1,
    batch=(),
    width=23,
    height=19,
    sh_degree=None,
    d=3,
    per_camera_colors=False,
    backgrounds=False,
    scale_range=(0.03, 0.25),
    spread=1.0,
    opacity_range=(0.05, 0.95),
):
    """A float64 scene on CPU: Gaussians in front of C cameras looking roughly along +z."""
    g = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    b = math.prod(batch)

    def rand(*shape):
        return torch.rand(*shape, generator=g, dtype=f64)

    means = torch.cat([(rand(b, n, 2) - 0.5) * 2.4 * spread, 2.0 + 2.0 * rand(b, n, 1)], -1)
    quats = torch.randn(b, n, 4, generator=g, dtype=f64)
    lo, hi = scale_range
    scales = lo * (hi / lo) ** rand(b, n, 3)
    opacities = opacity_range[0] + (opacity_range[1] - opacity_range[0]) * rand(b, n)
    lead = (b, c) if per_camera_colors else (b,)
    if sh_degree is None:
        colors = rand(*lead, n, d)
    else:
        colors = 0.5 * torch.randn(*lead, n, (sh_degree + 1) ** 2, 3, generator=g, dtype=f64)
    viewmats = torch.eye(4, dtype=f64).repeat(b, c, 1, 1)
    Ks = torch.zeros(b, c, 3, 3, dtype=f64)
    for bi in range(b):
        for ci in range(c):
            viewmats[bi, ci, :3, :3] = _rot((rand(3) - 0.5) * 0.3)
            viewmats[bi, ci, :3, 3] = (rand(3) - 0.5) * 0.4
            f = width * (0.9 + 0.3 * float(rand(1)))
            Ks[bi, ci] = torch.tensor([[f, 0, width / 2 + float(rand(1)) - 0.5], [0, f * 1.05, height / 2], [0, 0, 1]])
    scene = dict(means=means, quats=quats, scales=scales, opacities=opacities, colors=colors, viewmats=viewmats, Ks=Ks)
    scene = {k: v.reshape(*batch, *v.shape[1:]) for k, v in scene.items()}
    if backgrounds:
        scene["backgrounds"] = rand(b, c, d + 0).reshape(*batch, c, d)
    return scene


def safe_scene(seed, min_margin=2e-4, options=None, **kwargs):
    """The first scene from ``seed`` onward that keeps every pair clear of the splatter's discontinuities."""
    options = options or {}
    for s in range(seed, seed + 50):
        scene = random_scene(s, **kwargs)
        ref = reference_rasterization(
            **scene,
            width=kwargs.get("width", 23),
            height=kwargs.get("height", 19),
            **{"sh_degree": kwargs.get("sh_degree"), **options},
        )
        if ref[4] > min_margin:
            return scene, ref
    raise RuntimeError("no scene clear of thresholds")  # pragma: no cover


def cast(scene, dtype, device, requires_grad=False):
    out = {}
    for k, v in scene.items():
        v = v.to(device=device, dtype=dtype)
        if requires_grad:
            v.requires_grad_(True)
        out[k] = v
    return out


@pytest.fixture(autouse=True)
def _one_thread():
    # The test machine is shared; one intra-op thread avoids OpenMP barrier stalls. Restored after each test.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
