"""Stage 5: front-to-back alpha compositing per tile, with a hand-written, chunk-recomputing backward.

Tiles are grouped into chunks of similar intersection counts; each chunk is evaluated densely as
``[tiles, pixels, K]`` (see :mod:`kgs4d.rasterize._tile_math`), so memory follows the Gaussian-tile pairs of one
chunk, never ``N x H x W``. The backward recomputes each chunk instead of keeping an autograd tape.

Per pixel: ``alpha = min(0.99, opacity * exp(-power))`` with ``power = 0.5 (a dx^2 + c dy^2) + b dx dy`` and
``(dx, dy) = mean2d - (x + 0.5, y + 0.5)``; a pair is skipped when ``alpha < 1/255`` or the pixel centre lies
outside the Gaussian's ``radii`` box (unlike gsplat, ``power < 0``, which only rounding gives, is not skipped:
see :mod:`kgs4d.rasterize._tile_math`); compositing stops before the first Gaussian that would bring
the transmittance to ``<= 1e-4`` (gsplat semantics: it and all after it are excluded).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from kgs4d.rasterize._culling import cull_intersections
from kgs4d.rasterize._tile_math import ChunkState, chunk_backward, chunk_forward, may_need_float64, tile_basis

__all__ = ["DEFAULT_CHUNK_PAIRS", "DEFAULT_SAVED_PAIRS", "rasterize_to_pixels"]

DEFAULT_CHUNK_PAIRS = 1 << 20
"""Gaussian-pixel pairs evaluated at once (padding included): bounds the working memory of compositing."""

DEFAULT_SAVED_PAIRS = 1 << 27
"""Gaussian-pixel pairs whose forward state (two floats each) is kept for the backward; the rest is recomputed."""


_SMALL_CHUNK_SLOTS = 2048  # padded slots: 2048 x 64 pixels at tile 8


def _build_table(
    means2d: torch.Tensor, conics: torch.Tensor, colors: torch.Tensor, opacities: torch.Tensor, radii: torch.Tensor
) -> torch.Tensor:
    """Rows ``[x, y, a, b, c, opacity, rx, ry, colours..., 1]`` for the I * N Gaussians plus an empty dummy row."""
    ones = torch.ones_like(opacities)[..., None]
    table = torch.cat([means2d, conics, opacities[..., None], radii.to(means2d.dtype), colors, ones], dim=-1)
    table = table.reshape(-1, table.shape[-1])
    return torch.cat([table, torch.zeros_like(table[:1])], dim=0)


def _plan_chunks(counts: torch.Tensor, budget_slots: int) -> list[tuple[torch.Tensor, int]]:
    """Group non-empty tiles (by decreasing count) into chunks of at most ``budget_slots`` padded slots.

    A chunk never mixes tiles whose counts differ by more than a quarter of its largest, so padding stays small,
    unless it stays under ``_SMALL_CHUNK_SLOTS``: there the fixed cost of a chunk's torch ops outweighs padding.
    """
    order = torch.argsort(counts, descending=True, stable=True)
    sorted_counts = counts[order].cpu().numpy()
    n_nonempty = int(np.count_nonzero(sorted_counts))
    neg = -sorted_counts[:n_nonempty]
    chunks, start = [], 0
    while start < n_nonempty:
        k = int(sorted_counts[start])
        same_scale = int(np.searchsorted(neg, -int(np.ceil(0.75 * k)), side="right"))
        small = _SMALL_CHUNK_SLOTS // k
        stop = min(start + max(1, budget_slots // k), max(same_scale, start + small, start + 1), n_nonempty)
        chunks.append((order[start:stop], k))
        start = stop
    return chunks


def _chunk_slots(
    tiles: torch.Tensor, k: int, starts: torch.Tensor, counts: torch.Tensor, flatten_ids: torch.Tensor, dummy: int
) -> torch.Tensor:
    """Table rows of the ``k`` depth-sorted slots of each tile, the dummy row for padding, [n, k]."""
    rank = torch.arange(k, device=tiles.device)
    slots = starts[tiles, None] + rank
    valid = rank < counts[tiles, None]
    rows = flatten_ids[slots.clamp_max(max(flatten_ids.numel() - 1, 0))].to(torch.int64)
    return torch.where(valid, rows, torch.full_like(rows, dummy))


def _tile_origins(tiles: torch.Tensor, tile_width: int, tile_height: int, tile_size: int) -> torch.Tensor:
    local = tiles % (tile_width * tile_height)
    return torch.stack([local % tile_width, local // tile_width], dim=-1) * tile_size


def _tiles_to_image(tiles: torch.Tensor, n_images: int, th: int, tw: int, ts: int, h: int, w: int) -> torch.Tensor:
    """[I * th * tw, ts * ts, F] tile-major values -> [I, h, w, F] image (cropped)."""
    f = tiles.shape[-1]
    img = tiles.reshape(n_images, th, tw, ts, ts, f).permute(0, 1, 3, 2, 4, 5).reshape(n_images, th * ts, tw * ts, f)
    return img[:, :h, :w]


def _image_to_tiles(img: torch.Tensor, th: int, tw: int, ts: int) -> torch.Tensor:
    """Inverse of :func:`_tiles_to_image` (zero padding), [I * th * tw, ts * ts, F]."""
    n_images, h, w, f = img.shape
    padded = img.new_zeros(n_images, th * ts, tw * ts, f)
    padded[:, :h, :w] = img
    return padded.reshape(n_images, th, ts, tw, ts, f).permute(0, 1, 3, 2, 4, 5).reshape(-1, ts * ts, f)


class _RasterizeToPixels(torch.autograd.Function):
    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any,
        means2d: torch.Tensor,
        conics: torch.Tensor,
        colors: torch.Tensor,
        opacities: torch.Tensor,
        radii: torch.Tensor,
        isect_offsets: torch.Tensor,
        flatten_ids: torch.Tensor,
        width: int,
        height: int,
        tile_size: int,
        budget: tuple[int, int],
        stats: dict[str, int],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        n_images, th, tw = isect_offsets.shape
        chunk_pairs, saved_pairs = budget
        table = _build_table(means2d, conics, colors, opacities, radii)
        starts = isect_offsets.reshape(-1).to(torch.int64)
        counts = torch.cat([starts[1:], starts.new_tensor([flatten_ids.numel()])]) - starts
        origins = _tile_origins(torch.arange(starts.numel(), device=starts.device), tw, th, tile_size)
        starts, counts, flatten_ids = cull_intersections(
            table, starts, counts, flatten_ids, origins, tile_size, width, height
        )
        pixels = tile_size * tile_size
        plan = _plan_chunks(counts, max(1, chunk_pairs // pixels))
        basis = tile_basis(tile_size, table.device, table.dtype)
        check = may_need_float64(table, tile_size)
        out = table.new_zeros(n_images * th * tw, pixels, colors.shape[-1] + 1)
        keep = any(ctx.needs_input_grad[:4])
        saved: list[ChunkState | None] = []
        evaluated = composited = 0
        for tiles, k in plan:
            rows = _chunk_slots(tiles, k, starts, counts, flatten_ids, table.shape[0] - 1)
            origin = _tile_origins(tiles, tw, th, tile_size)
            state = chunk_forward(table, rows, origin, basis, tile_size, width, height, check)
            out[tiles] = torch.bmm(state.weights, state.feats)
            composited += int(torch.ceil(state.weights).sum())  # weights lie in [0, 1]: ceil counts the non-zero
            evaluated += rows.numel() * pixels
            saved.append(state if keep and evaluated <= saved_pairs else None)
        stats.update(pairs_evaluated=evaluated, pairs_composited=composited, n_chunks=len(plan))
        ctx.save_for_backward(means2d, conics, colors, opacities, radii, flatten_ids)
        ctx.layout = (starts, counts, plan, saved, basis, check, n_images, th, tw, tile_size, width, height)
        img = _tiles_to_image(out, n_images, th, tw, tile_size, height, width)
        return img[..., :-1].contiguous(), img[..., -1:].contiguous()

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_colors: torch.Tensor, grad_alphas: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        means2d, conics, colors, opacities, radii, flatten_ids = ctx.saved_tensors
        starts, counts, plan, saved, basis, check, n_images, th, tw, tile_size, width, height = ctx.layout
        table = _build_table(means2d, conics, colors, opacities, radii)
        grad_tiles = _image_to_tiles(torch.cat([grad_colors, grad_alphas], dim=-1).to(table.dtype), th, tw, tile_size)
        acc = table.new_zeros(table.shape[1] - 3, table.shape[0])  # one row per gradient: index_add_ is faster
        for (tiles, k), state in zip(plan, saved, strict=True):
            rows = _chunk_slots(tiles, k, starts, counts, flatten_ids, table.shape[0] - 1)
            if state is None:
                origin = _tile_origins(tiles, tw, th, tile_size)
                state = chunk_forward(table, rows, origin, basis, tile_size, width, height, check)
            slot_grads = chunk_backward(state, grad_tiles[tiles], basis)
            acc.index_add_(1, rows.reshape(-1), slot_grads.reshape(slot_grads.shape[0], -1))
        acc = acc[:, :-1].T.reshape(*opacities.shape, acc.shape[0])
        return (
            acc[..., 0:2].contiguous(),
            acc[..., 2:5].contiguous(),
            acc[..., 6:].contiguous(),
            acc[..., 5].contiguous(),
            *([None] * 8),
        )


def rasterize_to_pixels(
    means2d: torch.Tensor,
    conics: torch.Tensor,
    colors: torch.Tensor,
    opacities: torch.Tensor,
    image_width: int,
    image_height: int,
    tile_size: int,
    isect_offsets: torch.Tensor,
    flatten_ids: torch.Tensor,
    backgrounds: torch.Tensor | None = None,
    *,
    radii: torch.Tensor | None = None,
    chunk_pairs: int = DEFAULT_CHUNK_PAIRS,
    saved_pairs: int = DEFAULT_SAVED_PAIRS,
    stats: dict[str, int] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Composite depth-sorted Gaussians into images (gsplat's ``rasterize_to_pixels``).

    Args:
        means2d: projected centres, [I, N, 2] (I images).
        conics: inverse 2D covariances ``(a, b, c)``, [I, N, 3].
        colors: per-image colours (or any features), [I, N, D].
        opacities: per-image opacities, [I, N].
        image_width: W.
        image_height: H.
        tile_size: tile side used by ``isect_offsets``.
        isect_offsets: first intersection of each tile, [I, tile_height, tile_width].
        flatten_ids: Gaussian (index into ``[I * N]``) of each sorted intersection, [M].
        backgrounds: colours added with the final transmittance, [I, D].
        radii: integer half-widths of each Gaussian's pixel box, [I, N, 2]; ``None`` evaluates the whole of
            every intersected tile (gsplat's tile-dependent rule).
        chunk_pairs: working-memory budget in Gaussian-pixel pairs per chunk.
        saved_pairs: pairs whose forward state is kept for the backward (8 or 16 bytes each); chunks beyond
            it are recomputed in the backward.
        stats: a dict that receives ``pairs_evaluated``, ``pairs_composited`` and ``n_chunks``.

    Returns:
        ``(render_colors [I, H, W, D], render_alphas [I, H, W, 1])``.
    """
    if radii is None:
        radii = torch.full_like(means2d, float("inf"))
    image, alpha = _RasterizeToPixels.apply(
        means2d,
        conics,
        colors,
        opacities,
        radii,
        isect_offsets,
        flatten_ids,
        image_width,
        image_height,
        tile_size,
        (chunk_pairs, saved_pairs),
        {} if stats is None else stats,
    )
    if backgrounds is not None:
        image = image + (1.0 - alpha) * backgrounds[:, None, None, :]
    return image, alpha
