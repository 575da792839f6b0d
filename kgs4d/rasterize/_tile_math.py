"""Per-chunk arithmetic of the compositing stage: forward evaluation and the hand-written backward.

A chunk is ``n`` tiles padded to the same number ``K`` of depth-sorted intersections; every tensor here is
``[n, K, P]`` with ``P = tile_size^2`` pixels (row-major inside the tile). Coordinates are tile-local, centred on
the tile, so that the Gaussian exponent is one small matrix product with a fixed quadratic basis of the pixel
offsets: ``power = q @ basis`` with ``q`` the six coefficients of the quadratic form in ``(px, py)``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255.0
T_MIN = 1e-4

# Columns of the per-Gaussian table: x, y, conic a, b, c, opacity, radius x, radius y, colours..., 1.
_N_GEOM = 8


class ChunkState(NamedTuple):
    """What the backward of one chunk needs from the (recomputed) forward."""

    geom: torch.Tensor  # [n, K, 5]: tile-local x, y and conic a, b, c
    feats: torch.Tensor  # [n, K, D + 1]: colours and a column of ones
    gauss: torch.Tensor  # [n, K, P]: exp(-power)
    alpha: torch.Tensor  # [n, K, P]: alpha after clamp and thresholds (0 where skipped)
    one_minus: torch.Tensor  # [n, K, P]: 1 - alpha
    t_before: torch.Tensor  # [n, K, P]: transmittance in front of each Gaussian
    contrib: torch.Tensor  # [n, K, P] bool: before the stop
    weights: torch.Tensor  # [n, K, P]: alpha * t_before where contributing, else 0


def quadratic_basis(tile_size: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """``[1, px, py, px^2, px py, py^2]`` at the tile-centred pixel centres, [6, P]."""
    offs = torch.arange(tile_size, device=device, dtype=dtype) + 0.5 - 0.5 * tile_size
    py, px = torch.meshgrid(offs, offs, indexing="ij")
    px, py = px.reshape(-1), py.reshape(-1)
    return torch.stack([torch.ones_like(px), px, py, px * px, px * py, py * py])


def _quadratic_coeffs(geom: torch.Tensor) -> torch.Tensor:
    """Coefficients of ``0.5 (a dx^2 + c dy^2) + b dx dy`` with ``dx = x - px`` in the basis, [n, K, 6]."""
    x, y, a, b, c = geom.unbind(-1)
    return torch.stack(
        [0.5 * a * x * x + 0.5 * c * y * y + b * x * y, -(a * x + b * y), -(c * y + b * x), 0.5 * a, b, 0.5 * c],
        dim=-1,
    )


def _box_mask(
    geom: torch.Tensor, radii: torch.Tensor, origin: torch.Tensor, tile_size: int, width: int, height: int
) -> torch.Tensor:
    """Pixels whose centres lie strictly inside each Gaussian's box and inside the image, [n, K, P] bool."""
    n, k = geom.shape[:2]
    cols = torch.arange(tile_size, device=geom.device)
    offs = cols.to(geom.dtype) + 0.5 - 0.5 * tile_size
    in_x = (geom[..., 0, None] - offs).abs() < radii[..., 0, None]
    in_y = (geom[..., 1, None] - offs).abs() < radii[..., 1, None]
    in_x &= (origin[:, 0, None] + cols < width)[:, None, :]
    in_y &= (origin[:, 1, None] + cols < height)[:, None, :]
    return (in_y[..., :, None] & in_x[..., None, :]).reshape(n, k, tile_size * tile_size)


def chunk_forward(
    table: torch.Tensor,
    gid: torch.Tensor,
    origin: torch.Tensor,
    basis: torch.Tensor,
    tile_size: int,
    width: int,
    height: int,
) -> ChunkState:
    """Evaluate and composite one chunk front to back.

    Args:
        table: per-Gaussian rows (see ``_N_GEOM``), [I * N + 1, 9 + D]; the last row is an empty dummy.
        gid: table row of each slot (dummy for padding), [n, K].
        origin: pixel coordinates of the top-left corner of each tile, [n, 2].
        basis: :func:`quadratic_basis`, [6, P].
        tile_size: tile side.
        width: image width.
        height: image height.

    Returns:
        The chunk's state; ``weights`` composite the colours.
    """
    rows = table[gid]
    centre = origin.to(table.dtype) + 0.5 * tile_size
    geom = torch.cat([rows[..., :2] - centre[:, None, :], rows[..., 2:5]], dim=-1)
    gauss = torch.matmul(_quadratic_coeffs(geom), basis)
    gauss.neg_().exp_()
    keep = _box_mask(geom, rows[..., 6:8], origin, tile_size, width, height)
    keep &= gauss <= 1.0  # power >= 0
    alpha = gauss * rows[..., 5, None]
    alpha.clamp_max_(ALPHA_MAX).mul_(keep)
    alpha.masked_fill_(alpha < ALPHA_MIN, 0.0)
    one_minus = 1.0 - alpha
    t_incl = torch.cumprod(one_minus, dim=1)
    contrib = t_incl > T_MIN
    t_before = t_incl.div_(one_minus)
    weights = alpha * t_before
    weights.mul_(contrib)
    return ChunkState(geom, rows[..., _N_GEOM:], gauss, alpha, one_minus, t_before, contrib, weights)


def chunk_backward(state: ChunkState, grad_out: torch.Tensor, basis: torch.Tensor) -> torch.Tensor:
    """Gradients of one chunk with respect to its slots' Gaussians.

    Args:
        state: the recomputed :func:`chunk_forward` state.
        grad_out: cotangents of the composited ``[colours, alpha]`` per pixel, [n, P, D + 1].
        basis: :func:`quadratic_basis`, [6, P].

    Returns:
        Per-slot gradients ``[x, y, conic a, b, c, opacity, colours...]``, [n, K, 6 + D].
    """
    weights, alpha = state.weights, state.alpha
    gcx = torch.bmm(state.feats, grad_out.transpose(1, 2))  # d loss / d (w_k) at each pixel
    u = gcx * weights
    behind = u.sum(dim=1, keepdim=True) - u.cumsum_(dim=1)  # sum over j > k of gcx_j w_j
    grad_alpha = gcx.mul_(state.t_before).sub_(behind.div_(state.one_minus))
    grad_alpha.mul_(state.contrib & (alpha > 0) & (alpha < ALPHA_MAX))
    grad_feats = torch.bmm(weights, grad_out)
    grad_opacity = (grad_alpha * state.gauss).sum(dim=-1)
    grad_power = grad_alpha.mul_(alpha).neg_()
    mom = torch.matmul(grad_power, basis.T)  # d loss / d q
    m0, m1, m2, m3, m4, m5 = mom.unbind(-1)
    x, y, a, b, c = state.geom.unbind(-1)
    grads = [
        m0 * (a * x + b * y) - m1 * a - m2 * b,
        m0 * (c * y + b * x) - m1 * b - m2 * c,
        0.5 * m0 * x * x - m1 * x + 0.5 * m3,
        m0 * x * y - m1 * y - m2 * x + m4,
        0.5 * m0 * y * y - m2 * y + 0.5 * m5,
        grad_opacity,
    ]
    return torch.cat([torch.stack(grads, dim=-1), grad_feats[..., :-1]], dim=-1)
