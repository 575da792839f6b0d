from __future__ import annotations

import torch

from kgs4d.rasterize import rasterization

from .conftest import cast, random_scene


def _update_state(state, info):
    """What gsplat's DefaultStrategy._update_state reads from meta (absgrad=False, packed=False; gsplat 1.5.3)."""
    for key in ("width", "height", "n_cameras", "radii", "gaussian_ids", "means2d"):
        assert key in info, f"{key} is required but missing."
    grads = info["means2d"].grad.clone()
    grads[..., 0] *= info["width"] / 2.0 * info["n_cameras"]
    grads[..., 1] *= info["height"] / 2.0 * info["n_cameras"]
    sel = (info["radii"] > 0.0).all(dim=-1)  # [C, N]
    gs_ids = torch.where(sel)[1]
    state["grad2d"].index_add_(0, gs_ids, grads[sel].norm(dim=-1))
    state["count"].index_add_(0, gs_ids, torch.ones_like(gs_ids, dtype=torch.float32))
    radii = info["radii"].max(dim=-1).values
    state["radii"][gs_ids] = torch.maximum(
        state["radii"][gs_ids], radii[sel] / float(max(info["width"], info["height"]))
    )


def test_meta_feeds_gsplat_densification_bookkeeping():
    scene = random_scene(4, n=30, c=2)
    scene["means"][:5, 2] = -1.0  # behind every camera: culled
    inputs = cast(scene, torch.float32, "cpu", True)
    colors, alphas, info = rasterization(**inputs, width=23, height=19)
    info["means2d"].retain_grad()  # what step_pre_backward does
    (colors.sum() + alphas.sum()).backward()
    assert info["means2d"].grad.shape == (2, 30, 2)
    assert info["radii"].shape == (2, 30, 2) and info["radii"].dtype == torch.int32
    assert bool((info["radii"][:, :5] == 0).all())
    visible = (info["radii"] > 0).all(-1)
    # visible Gaussians get a view-space gradient (except one whose pixels are all skipped or occluded)
    assert float((info["means2d"].grad[visible].norm(dim=-1) > 0).float().mean()) > 0.8
    assert float(info["means2d"].grad[~visible].abs().sum()) == 0.0
    for key in ("depths", "conics", "opacities", "tiles_per_gauss", "isect_ids", "flatten_ids", "isect_offsets"):
        assert key in info
    assert info["gaussian_ids"] is None and info["camera_ids"] is None and info["batch_ids"] is None  # unpacked
    assert info["isect_offsets"].shape == (2, info["tile_height"], info["tile_width"])
    state = {"grad2d": torch.zeros(30), "count": torch.zeros(30), "radii": torch.zeros(30)}
    _update_state(state, info)
    assert bool((state["count"][:5] == 0).all()) and bool((state["count"][visible.any(0)] > 0).all())
    assert float(state["grad2d"].sum()) > 0
    assert float(state["count"].max()) == 2.0
