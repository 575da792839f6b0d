"""The intersection culling drops only tiles where no pixel centre can reach alpha >= 1/255 (brute force)."""

from __future__ import annotations

import math

import torch

from kgs4d.rasterize._culling import _reachable
from kgs4d.rasterize._tile_math import ALPHA_MIN


def _brute_force(geom: torch.Tensor, origin: torch.Tensor, tile_size: int, width: int, height: int) -> torch.Tensor:
    """Per intersection: some pixel centre of the tile, inside the box and the image, has alpha >= 1/255."""
    offs = torch.arange(tile_size, dtype=geom.dtype) + 0.5
    px = origin[:, 0, None, None].to(geom.dtype) + offs[None, None, :]
    py = origin[:, 1, None, None].to(geom.dtype) + offs[None, :, None]
    x, y, a, b, c, o, rx, ry = (v[:, None, None] for v in geom.unbind(-1))
    dx, dy = x - px, y - py
    power = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
    ok = (o * torch.exp(-power) >= ALPHA_MIN) & (dx.abs() < rx) & (dy.abs() < ry) & (px < width) & (py < height)
    return ok.flatten(1).any(-1)


def test_culling_keeps_every_contributing_tile_and_drops_some() -> None:
    g = torch.Generator().manual_seed(0)
    m, tile_size, width, height = 4000, 8, 60, 44
    angle = math.pi * torch.rand(m, generator=g, dtype=torch.float64)
    s1, s2 = 0.3 + 6.0 * torch.rand(2, m, generator=g, dtype=torch.float64)
    cos, sin = torch.cos(angle), torch.sin(angle)
    cov = torch.stack(
        [cos * cos * s1**2 + sin * sin * s2**2, cos * sin * (s1**2 - s2**2), sin * sin * s1**2 + cos * cos * s2**2]
    )
    det = cov[0] * cov[2] - cov[1] ** 2
    conic = torch.stack([cov[2] / det, -cov[1] / det, cov[0] / det], -1)
    radius = torch.ceil(3.0 * torch.stack([cov[0], cov[2]], -1).sqrt())
    radius[: m // 4] = float("inf")
    mean = torch.rand(m, 2, generator=g, dtype=torch.float64) * torch.tensor([width, height])
    opacity = torch.rand(m, generator=g, dtype=torch.float64)
    geom = torch.cat([mean, conic, opacity[:, None], radius], -1)
    origin = torch.stack([torch.randint(0, 8, (m,), generator=g), torch.randint(0, 6, (m,), generator=g)], -1) * 8
    kept = _reachable(geom, origin, tile_size, width, height)
    needed = _brute_force(geom, origin, tile_size, width, height)
    assert bool((kept | ~needed).all())  # nothing that contributes is dropped
    assert int((~kept).sum()) > m // 4  # and the test is not vacuous
    assert int((kept & ~needed).sum()) < m // 50  # the bound is tight up to the margin
