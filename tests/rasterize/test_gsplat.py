from __future__ import annotations

import pytest
import torch

from kgs4d.rasterize import rasterization

from .conftest import cast, random_scene

gsplat = pytest.importorskip("gsplat")
pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="gsplat needs CUDA")


def test_matches_gsplat_rasterization():
    # gsplat evaluates every pixel of an intersected tile; kgs4d only those inside the Gaussian's box, so pixels
    # just outside a 3-sigma box may differ by at most a 3-sigma tail (alpha <= opacity * exp(-4.5)).
    scene = cast(random_scene(0, n=200, c=2, width=64, height=48), torch.float32, "cuda")
    ours = rasterization(**scene, width=64, height=48)
    theirs = gsplat.rasterization(**scene, width=64, height=48)
    torch.testing.assert_close(ours[2]["radii"], theirs[2]["radii"].reshape(ours[2]["radii"].shape))
    torch.testing.assert_close(ours[2]["means2d"], theirs[2]["means2d"], rtol=1e-4, atol=1e-3)
    assert float((ours[0] - theirs[0]).abs().mean()) < 1e-2
