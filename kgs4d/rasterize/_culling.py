"""Drop tile intersections whose tile holds no pixel centre at which the Gaussian reaches ``alpha >= 1/255``.

The tile lists of :func:`kgs4d.rasterize.isect_tiles` follow each Gaussian's axis-aligned box (gsplat's rule, kept
in ``meta``); a thin or tilted ellipse covers only part of that box. Compositing would evaluate all pixels of the
dropped tiles and skip every one of them, so dropping them changes no output or gradient, only the work.

A pair is skipped when ``opacity * exp(-power) < 1/255``, i.e. ``power > log(255 opacity)``. The power is a
convex quadratic of the offset, so its minimum over the rectangle of the tile's pixel centres that lie in the box
is 0 (centre inside) or lies on one of the rectangle's four edges, where it is a 1D quadratic with a closed-form
minimiser. An intersection is kept when that minimum is within a margin of the threshold.
"""

from __future__ import annotations

import torch

from kgs4d.rasterize._tile_math import ALPHA_MIN

_MARGIN = 1e-3  # in power units (alpha changes by 0.1%): rounding of the compositing's own evaluation is ~1e-6


def _edge_min(
    fixed: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor, p: torch.Tensor, q: torch.Tensor, b: torch.Tensor
) -> torch.Tensor:
    """Minimum over ``v in [lo, hi]`` of ``0.5 p fixed^2 + b fixed v + 0.5 q v^2`` (``q > 0``)."""
    v = torch.minimum(torch.maximum(-b * fixed / q, lo), hi)
    return 0.5 * p * fixed * fixed + b * fixed * v + 0.5 * q * v * v


def _min_power(
    d0: torch.Tensor, d1: torch.Tensor, e0: torch.Tensor, e1: torch.Tensor, conic: torch.Tensor
) -> torch.Tensor:
    """Minimum of ``0.5 a dx^2 + b dx dy + 0.5 c dy^2`` over ``dx in [d0, d1]``, ``dy in [e0, e1]``, [M]."""
    a, b, c = conic.unbind(-1)
    edges = torch.stack(
        [
            _edge_min(d0, e0, e1, a, c, b),
            _edge_min(d1, e0, e1, a, c, b),
            _edge_min(e0, d0, d1, c, a, b),
            _edge_min(e1, d0, d1, c, a, b),
        ]
    ).amin(0)
    centre_inside = (d0 <= 0) & (d1 >= 0) & (e0 <= 0) & (e1 >= 0)
    return torch.where(centre_inside, torch.zeros_like(edges), edges)


def _reachable(geom: torch.Tensor, origin: torch.Tensor, tile_size: int, width: int, height: int) -> torch.Tensor:
    """Whether some pixel centre of the tile lies in the box and reaches ``alpha >= 1/255``, [M] bool.

    ``geom`` is ``[x, y, a, b, c, opacity, rx, ry]`` per intersection, ``origin`` the tile's corner, [M, 2].
    """
    mean, conic, opacity, radius = geom[:, :2], geom[:, 2:5], geom[:, 5], geom[:, 6:8]
    first = origin.to(geom.dtype) + 0.5
    last = torch.minimum(first + (tile_size - 1), first.new_tensor([width - 0.5, height - 0.5]))
    lo = torch.maximum(first, mean - radius) - mean
    hi = torch.minimum(last, mean + radius) - mean
    power = _min_power(lo[:, 0], hi[:, 0], lo[:, 1], hi[:, 1], conic)
    limit = torch.log(opacity.clamp_min(1e-30) / ALPHA_MIN)
    return (power <= limit + _MARGIN) & (lo <= hi).all(-1)


def cull_intersections(
    table: torch.Tensor,
    starts: torch.Tensor,
    counts: torch.Tensor,
    flatten_ids: torch.Tensor,
    origins: torch.Tensor,
    tile_size: int,
    width: int,
    height: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Keep the intersections that can contribute, in order.

    Args:
        table: per-Gaussian rows ``[x, y, a, b, c, opacity, rx, ry, ...]``, [I * N + 1, F].
        starts: first intersection of each tile, [T].
        counts: intersections of each tile, [T].
        flatten_ids: table row of each intersection, sorted by tile then depth, [M].
        origins: pixel coordinates of each tile's top-left corner, [T, 2].
        tile_size: tile side.
        width: image width.
        height: image height.

    Returns:
        ``(starts [T], counts [T], flatten_ids [M'])`` of the kept intersections.
    """
    tile_of = torch.repeat_interleave(torch.arange(counts.numel(), device=counts.device), counts)
    geom = table.index_select(0, flatten_ids.to(torch.int64))[:, :8]
    keep = _reachable(geom, origins.index_select(0, tile_of), tile_size, width, height)
    kept_before = torch.cat([keep.new_zeros(1, dtype=torch.int64), torch.cumsum(keep, 0)])
    new_starts = kept_before[starts]
    return new_starts, kept_before[starts + counts] - new_starts, flatten_ids[keep]
