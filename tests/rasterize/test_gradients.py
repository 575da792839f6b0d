from __future__ import annotations

import math

import pytest
import torch

from kgs4d.rasterize import rasterization

from .conftest import cast, random_scene, safe_scene
from .reference import reference_rasterization

W, H = 23, 19


def _grads(fn, scene, cot_c, cot_a, **options):
    out_c, out_a = fn(**scene, width=W, height=H, **options)[:2]
    loss = (out_c * cot_c.to(out_c)).sum() + (out_a * cot_a.to(out_a)).sum()
    return torch.autograd.grad(loss, list(scene.values()), allow_unused=True)


def _compare(scene, ref, dtype, device, **options):
    g = torch.Generator().manual_seed(0)
    cot_c = torch.randn(ref[0].shape, generator=g, dtype=torch.float64)
    cot_a = torch.randn(ref[1].shape, generator=g, dtype=torch.float64)
    ours = _grads(rasterization, cast(scene, dtype, device, True), cot_c.to(device), cot_a.to(device), **options)
    theirs = _grads(reference_rasterization, cast(scene, torch.float64, "cpu", True), cot_c, cot_a, **options)
    for name, a, b in zip(scene, ours, theirs, strict=True):
        if b is None:  # colours and backgrounds are unused in the depth-only modes
            assert name in ("colors", "backgrounds") and options.get("render_mode") in ("D", "ED")
            assert a is None or float(a.abs().max()) == 0.0
            continue
        a = a.cpu().double()
        scale = float(b.abs().max())
        assert scale > 0, name
        rtol, atol = (1e-5, 1e-7 * scale) if dtype == torch.float64 else (1e-4, 1e-4 * scale)
        torch.testing.assert_close(a, b, rtol=rtol, atol=atol, msg=lambda m, n=name: f"{n}: {m}")


@pytest.mark.parametrize("seed", range(3))
def test_gradients_match_reference(seed, dtype, device):
    scene, ref = safe_scene(20 * seed + 1, n=24, c=2, backgrounds=True)
    _compare(scene, ref, dtype, device)


@pytest.mark.parametrize("sh_degree", [1, 3])
def test_sh_gradients_match_reference(sh_degree, dtype, device):
    scene, ref = safe_scene(80, n=16, sh_degree=sh_degree, options={"sh_degree": sh_degree})
    _compare(scene, ref, dtype, device, sh_degree=sh_degree)


@pytest.mark.parametrize(
    "options",
    [{"render_mode": "RGB+ED"}, {"render_mode": "D"}, {"rasterize_mode": "antialiased", "radius_mode": "opacity"}],
)
def test_mode_gradients_match_reference(options, device):
    scene, ref = safe_scene(90, n=16, batch=(1, 2), backgrounds=True, options=options)
    _compare(scene, ref, torch.float64, device, **options)


NAMES = ["means", "quats", "scales", "opacities", "colors", "viewmats", "backgrounds"]


@pytest.mark.parametrize("name", NAMES + ["sh"])
def test_gradcheck(name):
    w, h = 9, 7
    sh = 2 if name == "sh" else None
    scene, _ = safe_scene(
        5, min_margin=1e-3, n=5, width=w, height=h, sh_degree=sh, backgrounds=True, scale_range=(0.1, 0.3)
    )
    key = "colors" if name == "sh" else name
    fixed = {k: v for k, v in scene.items() if k != key}

    def fn(x):
        c, a, _ = rasterization(**fixed, **{key: x}, width=w, height=h, tile_size=4, sh_degree=sh)
        return c, a

    x = scene[key].clone().requires_grad_(True)
    assert fn(x)[1].max() > 0.3
    assert torch.autograd.gradcheck(fn, (x,), eps=1e-7, atol=1e-6, rtol=1e-4)


def test_means2d_gradient_is_view_space_gradient():
    scene = cast(random_scene(3, n=10), torch.float64, "cpu", True)
    colors, alphas, meta = rasterization(**scene, width=W, height=H)
    meta["means2d"].retain_grad()
    colors.sum().backward()
    grad = meta["means2d"].grad
    assert grad is not None and grad.shape == (1, 10, 2)
    visible = (meta["radii"] > 0).all(-1)
    assert float((grad[visible].abs().sum(-1) > 0).float().mean()) > 0.8
    assert float(grad[~visible].abs().sum()) == 0.0


def test_clamped_alpha_and_saturation_gradients():
    # Opacities up to 1: alphas hit the 0.99 clamp and pixels saturate (the 1e-4 stop) in front of later Gaussians.
    # Many events bring some pair within ~1e-5 of a threshold, so this runs in float64 (errors ~1e-13).
    opts = dict(n=60, opacity_range=(0.9, 1.0), scale_range=(0.3, 0.6), backgrounds=True)
    scene, ref = safe_scene(600, min_margin=1e-7, **opts)
    assert ref[5]["stopped"] > 0 and ref[5]["clamped"] > 0
    _compare(scene, ref, torch.float64, "cpu")
    colors, alphas, _ = rasterization(**scene, width=W, height=H)
    torch.testing.assert_close(colors, ref[0], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("options", [{"saved_pairs": 0}, {"saved_pairs": 3000, "chunk_pairs": 500}])
def test_recomputed_backward_equals_saved(options):
    scene = random_scene(9, n=40, opacity_range=(0.3, 1.0))
    inputs = cast(scene, torch.float64, "cpu", True)
    cot = torch.randn(1, H, W, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))

    def grads(**kw):
        colors, alphas, _ = rasterization(**inputs, width=W, height=H, **kw)
        return torch.autograd.grad((colors * cot).sum() + alphas.sum(), list(inputs.values()))

    for a, b in zip(grads(), grads(**options), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def _needles(dtype, n=12, width=32, height=32, tile_size=16, short=1e-3):
    """2D needles (sigma 6 px by ``short`` px: conics up to 1e6) in float32-rounded values, and their tile lists.

    Each needle is centred on a pixel centre, along a direction (1, 0), (1, 1), (0, 1), (-1, 1) or (2, 1) that
    meets other pixel centres, so that pixels see it at full strength.
    """
    from kgs4d.rasterize import isect_offset_encode, isect_tiles

    g = torch.Generator().manual_seed(3)
    directions = torch.tensor([0.0, math.pi / 4, math.pi / 2, 3 * math.pi / 4, math.atan2(1, 2)], dtype=torch.float64)
    angle = directions[torch.arange(n) % 5]
    cos, sin = angle.cos(), angle.sin()
    long, short = 6.0**2, short**2
    xx, xy, yy = cos**2 * long + sin**2 * short, cos * sin * (long - short), sin**2 * long + cos**2 * short
    det = xx * yy - xy * xy
    conics = torch.stack([yy / det, -xy / det, xx / det], -1)[None].float()
    means2d = (torch.randint(4, width - 4, (1, n, 2), generator=g) + 0.5).float()
    radii = torch.stack([(3 * xx.sqrt()).ceil(), (3 * yy.sqrt()).ceil()], -1)[None].int()
    depths = torch.rand(1, n, generator=g, dtype=torch.float64) + 1
    _, ids, flatten = isect_tiles(means2d, radii, depths, tile_size, 2, 2)
    offsets = isect_offset_encode(ids, 1, 2, 2)
    colors = torch.rand(1, n, 3, generator=g, dtype=torch.float64)
    opacities = 0.3 + 0.6 * torch.rand(1, n, generator=g, dtype=torch.float64)
    inputs = [t.to(dtype).requires_grad_() for t in (means2d, conics, colors, opacities)]
    return inputs, (width, height, tile_size, offsets, flatten), radii


def test_needles_in_float32_match_float64():
    """Conics of 1e6 (eps2d = 0): the tile-centred expansion cancels, the float64 fallback keeps float32 exact."""
    from kgs4d.rasterize import rasterize_to_pixels

    results = {}
    for dtype in (torch.float32, torch.float64):
        inputs, layout, radii = _needles(dtype)
        colors, alphas = rasterize_to_pixels(*inputs, *layout, radii=radii)
        g = torch.Generator().manual_seed(4)
        loss = (colors * torch.randn(colors.shape, generator=g).to(dtype)).sum() + alphas.sum()
        results[dtype] = (colors.detach(), alphas.detach(), *torch.autograd.grad(loss, inputs))
    assert float(results[torch.float64][1].max()) > 0.3  # the needles are seen
    names = ["colors", "alphas", "means2d", "conics", "colors grad", "opacities grad"]
    for name, a, b in zip(names, results[torch.float32], results[torch.float64], strict=True):
        scale = float(b.abs().max())
        torch.testing.assert_close(a.double(), b, rtol=1e-3, atol=1e-4 * scale, msg=lambda m, n=name: f"{n}: {m}")


@pytest.mark.parametrize("short", [1.0, 0.05, 1e-3])
def test_the_per_call_bound_never_skips_a_chunk_that_needs_float64(monkeypatch, short):
    import kgs4d.rasterize._tile_math as tile_math
    import kgs4d.rasterize.compositing as compositing
    from kgs4d.rasterize import rasterize_to_pixels

    inputs, layout, radii = _needles(torch.float32, short=short)
    bound, needed = [], []
    real_bound, real_check = compositing.may_need_float64, tile_math._needs_float64
    monkeypatch.setattr(compositing, "may_need_float64", lambda *a: bound.append(real_bound(*a)) or True)
    monkeypatch.setattr(tile_math, "_needs_float64", lambda geom: needed.append(real_check(geom)) or needed[-1])
    rasterize_to_pixels(*inputs, *layout, radii=radii)
    assert len(bound) == 1 and needed
    assert bound[0] or not any(needed)  # a chunk that needs float64 is never skipped
    assert bound[0] == (short < 1.0) and any(needed) == (short < 1.0)  # 1 px: skipped; 0.05 px: conics of 400
