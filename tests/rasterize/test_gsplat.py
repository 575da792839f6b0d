from __future__ import annotations

import pytest
import torch

from kgs4d.rasterize import rasterization

from .conftest import cast, random_scene

gsplat = pytest.importorskip("gsplat")
pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="gsplat needs CUDA")


def test_matches_gsplat_rasterization():
    # gsplat (>= 1.5) boxes a Gaussian at min(3.33, sqrt(2 ln(255 opacity))) sigma, kgs4d's radius_mode="opacity";
    # it evaluates every pixel of an intersected tile, kgs4d only those inside the box, so pixels just outside a box
    # may differ by a tail (alpha <= opacity * exp(-3.33^2 / 2)). Opacities here stay below both alpha clamps.
    scene = cast(random_scene(0, n=200, c=2, width=64, height=48), torch.float32, "cuda")
    ours = rasterization(**scene, width=64, height=48, radius_mode="opacity")
    theirs = gsplat.rasterization(**scene, width=64, height=48, packed=False)
    radii, their_radii = ours[2]["radii"], theirs[2]["radii"]
    assert their_radii.shape == radii.shape  # [C, N, 2]: gsplat >= 1.5
    assert int((radii - their_radii).abs().max()) <= 1  # ceil of float32 products, fast-math log in CUDA
    assert float((radii == their_radii).all(-1).float().mean()) > 0.99
    both = (radii > 0).all(-1) & (their_radii > 0).all(-1)
    torch.testing.assert_close(ours[2]["means2d"][both], theirs[2]["means2d"][both], rtol=1e-4, atol=1e-3)
    assert float((ours[0] - theirs[0]).abs().mean()) < 1e-2
