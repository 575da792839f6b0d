"""Stage 4: Gaussian-tile intersections, one global sort of packed int64 keys, and per-tile offsets.

Each key is ``image_id << (32 + tile_n_bits) | tile_id << 32 | depth_bits`` (gsplat's ``isect_ids``): the bits of
the float32 depth, which order like the depths themselves for positive values. Sorting the keys once sorts the
intersections by image, then tile, then depth.
"""

from __future__ import annotations

import math

import torch

__all__ = ["isect_offset_encode", "isect_tiles"]


def _tile_n_bits(tile_width: int, tile_height: int) -> int:
    return int(math.floor(math.log2(max(tile_width * tile_height, 1)))) + 1


def isect_tiles(
    means2d: torch.Tensor,
    radii: torch.Tensor,
    depths: torch.Tensor,
    tile_size: int,
    tile_width: int,
    tile_height: int,
    sort: bool = True,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Intersect the screen-space box of every Gaussian with the tile grid.

    A Gaussian with radii ``(rx, ry)`` touches the tiles ``floor((x - rx) / s) <= tx < ceil((x + rx) / s)``
    (and likewise in y), clamped to the grid; Gaussians with a zero radius touch none.

    Args:
        means2d: projected centres, [I, N, 2] (I = images = batches x cameras).
        radii: integer half-widths of the boxes, [I, N, 2].
        depths: camera-space depths, [I, N].
        tile_size: tile side in pixels.
        tile_width: number of tiles along x.
        tile_height: number of tiles along y.
        sort: sort the intersections by key.

    Returns:
        ``(tiles_per_gauss [I, N] int32, isect_ids [M] int64, flatten_ids [M] int32)``; ``flatten_ids`` index
        the flattened ``[I * N]`` Gaussians.
    """
    n_images, n = depths.shape
    device = means2d.device
    m2d = means2d.detach()
    r = radii.to(m2d.dtype)
    lo = torch.floor((m2d - r) / tile_size)
    hi = torch.ceil((m2d + r) / tile_size)
    limits = torch.tensor([tile_width, tile_height], device=device, dtype=m2d.dtype)
    lo = torch.minimum(lo.clamp_min(0.0), limits).to(torch.int64)
    hi = torch.minimum(hi.clamp_min(0.0), limits).to(torch.int64)
    extent = (hi - lo).clamp_min(0)
    visible = (radii > 0).all(dim=-1)
    tiles_per_gauss = torch.where(visible, extent[..., 0] * extent[..., 1], torch.zeros_like(extent[..., 0]))
    counts = tiles_per_gauss.reshape(-1)
    gid = torch.repeat_interleave(torch.arange(n_images * n, device=device), counts)
    starts = torch.cumsum(counts, 0) - counts
    local = torch.arange(gid.numel(), device=device) - starts[gid]
    lo_flat, width_flat = lo.reshape(-1, 2)[gid], extent.reshape(-1, 2)[gid, 0]
    tx = lo_flat[:, 0] + local % width_flat.clamp_min(1)
    ty = lo_flat[:, 1] + local // width_flat.clamp_min(1)
    tile_id = ty * tile_width + tx
    image_id = gid // max(n, 1)
    depth_bits = depths.detach().to(torch.float32).reshape(-1)[gid].view(torch.int32).to(torch.int64) & 0xFFFFFFFF
    shift = 32 + _tile_n_bits(tile_width, tile_height)
    isect_ids = (image_id << shift) | (tile_id << 32) | depth_bits
    flatten_ids = gid.to(torch.int32)
    if sort:
        isect_ids, order = torch.sort(isect_ids, stable=True)
        flatten_ids = flatten_ids[order]
    return tiles_per_gauss.to(torch.int32), isect_ids, flatten_ids


def isect_offset_encode(isect_ids: torch.Tensor, n_images: int, tile_width: int, tile_height: int) -> torch.Tensor:
    """Index of the first intersection of every tile in the sorted ``isect_ids`` (gsplat's offsets).

    Args:
        isect_ids: sorted keys from :func:`isect_tiles`, [M].
        n_images: number of images I.
        tile_width: tiles along x.
        tile_height: tiles along y.

    Returns:
        Offsets, [I, tile_height, tile_width] int32; an empty tile's offset is the next tile's.
    """
    n_bits = _tile_n_bits(tile_width, tile_height)
    n_tiles = tile_width * tile_height
    keys = isect_ids >> 32
    linear = (keys >> n_bits) * n_tiles + (keys & ((1 << n_bits) - 1))
    queries = torch.arange(n_images * n_tiles, device=isect_ids.device, dtype=torch.int64)
    offsets = torch.searchsorted(linear, queries)
    return offsets.to(torch.int32).reshape(n_images, tile_height, tile_width)
