"""Initial Gaussians: random points in the scene box, and the raw parameter layout of :mod:`kgs4d.gaussians`."""

from __future__ import annotations

import math

import torch
from kornia.core.check import KORNIA_CHECK_SHAPE

from kgs4d.data.frame import PointCloud
from kgs4d.data.validate import DatasetError
from kgs4d.gaussians import rgb_to_sh0

__all__ = ["init_gaussians", "nearest_neighbor_distances", "random_points"]

CHUNK_ELEMENTS = 1 << 24
"""Distances held at once by the default chunking of :func:`nearest_neighbor_distances`."""

MIN_SQUARED_DISTANCE = 1e-7
"""Floor of the mean squared neighbour distance (3D-GS's ``clamp_min(dist2, 1e-7)``): no zero or -inf log-scale."""


def random_points(
    bounds: tuple[torch.Tensor, torch.Tensor], n: int, generator: torch.Generator | None = None
) -> PointCloud:
    """Uniform random points with uniform random colours in a box.

    kgs4d starts a scene without a point cloud from these (``init_points``, 2000 by default as 4D-GS on D-NeRF)
    in ``scene.bounds``. 4D-GS's random start differs: its points fill [-1.3, 1.3]^3 and are all grey (colours
    0.5 to 0.5011), where kgs4d's fill the scene box (D-NeRF: [-1.5, 1.5]^3) with colours uniform in [0, 1].

    Args:
        bounds: the box ``(min [3], max [3])``; the points take its dtype and device.
        n: number of points, >= 1.
        generator: random generator (on the bounds' device), for reproducible points.

    Returns:
        The point cloud, points [n, 3] in the box and colours [n, 3] in [0, 1].
    """
    lo, hi = bounds
    KORNIA_CHECK_SHAPE(lo, ["3"])
    KORNIA_CHECK_SHAPE(hi, ["3"])
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    u = torch.rand(n, 3, generator=generator, dtype=lo.dtype, device=lo.device)
    colors = torch.rand(n, 3, generator=generator, dtype=lo.dtype, device=lo.device)
    return PointCloud(points=lo + u * (hi - lo), colors=colors)


def nearest_neighbor_distances(points: torch.Tensor, k: int = 3, *, chunk_size: int | None = None) -> torch.Tensor:
    """Distances from each point to its k nearest other points, by brute force in chunks of queries.

    Memory stays bounded by ``chunk_size x P`` distances at a time (no CUDA extension). ``k + 4`` candidates are
    picked with the matrix-product form of the distance on centred points, then their distances are recomputed
    exactly from the coordinate differences and the k smallest kept, so the result does not suffer the
    cancellation of ``|a|^2 + |b|^2 - 2 a.b``.

    Args:
        points: positions, [P, 3], P > k.
        k: neighbours per point.
        chunk_size: query points per chunk; default ``CHUNK_ELEMENTS // P`` (about 64 MB of float32 a chunk).

    Returns:
        Distances in increasing order, [P, k].
    """
    KORNIA_CHECK_SHAPE(points, ["P", "3"])
    if not 1 <= k < points.shape[0]:
        raise ValueError(f"k must lie in [1, P - 1] = [1, {points.shape[0] - 1}], got {k}")
    if chunk_size is None:
        chunk_size = max(1, CHUNK_ELEMENTS // points.shape[0])
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be at least 1, got {chunk_size}")
    candidates = min(k + 4, points.shape[0] - 1)
    centred = points - points.mean(dim=0)
    sq = (centred * centred).sum(dim=-1)
    out = []
    for start in range(0, points.shape[0], chunk_size):
        query = centred[start : start + chunk_size]
        rows = torch.arange(start, start + query.shape[0], device=points.device)
        d2 = sq[rows, None] + sq[None, :] - 2.0 * query @ centred.T
        d2[torch.arange(query.shape[0], device=points.device), rows] = math.inf  # a point is not its own neighbour
        index = torch.topk(d2, candidates, dim=-1, largest=False).indices
        exact = (centred[index] - query[:, None, :]).square().sum(dim=-1)
        out.append(exact.sort(dim=-1).values[:, :k].sqrt())
    return torch.cat(out)


def init_gaussians(
    points: PointCloud, *, sh_degree: int = 3, opacity: float = 0.1, chunk_size: int | None = None
) -> dict[str, torch.Tensor]:
    """Raw Gaussian parameters (layout of :mod:`kgs4d.gaussians`) at the points of a cloud, as 3D-GS starts.

    Means are the points, quaternions the identity ``(1, 0, 0, 0)``, all three log-scales the log of the root mean
    square distance to the 3 nearest neighbours (3D-GS's ``distCUDA2`` and gsplat's trainer: ``sqrt`` of the mean
    squared distance, floored at 1e-7 before the root), opacities the logit of ``opacity``, ``sh0`` the colours and
    ``shN`` zeros.

    Args:
        points: the cloud, at least 2 points (fewer than 4 use the neighbours there are).
        sh_degree: spherical-harmonic degree, K = (sh_degree + 1) ** 2 bases.
        opacity: initial opacity in (0, 1).
        chunk_size: query points per chunk of the neighbour search (default: memory-bounded).

    Returns:
        ``means [N, 3]``, ``quats [N, 4]``, ``scales [N, 3]``, ``opacities [N]``, ``sh0 [N, 1, 3]``,
        ``shN [N, K - 1, 3]``, on the points' device and dtype.
    """
    means, colors = points.points, points.colors
    KORNIA_CHECK_SHAPE(means, ["N", "3"])
    KORNIA_CHECK_SHAPE(colors, ["N", "3"])
    n = means.shape[0]
    if n < 2 or colors.shape[0] != n:
        raise DatasetError(f"init_gaussians needs at least 2 points with one colour each, got {n} and {len(colors)}")
    if not 0.0 < opacity < 1.0:
        raise ValueError(f"opacity must lie in (0, 1), got {opacity}")
    if sh_degree < 0:
        raise ValueError(f"sh_degree must be >= 0, got {sh_degree}")
    dist = nearest_neighbor_distances(means, min(3, n - 1), chunk_size=chunk_size)
    mean_sq = dist.square().mean(dim=-1).clamp_min(MIN_SQUARED_DISTANCE)
    log_scale = 0.5 * torch.log(mean_sq)
    quats = torch.zeros(n, 4, dtype=means.dtype, device=means.device)
    quats[:, 0] = 1.0
    bases = (sh_degree + 1) ** 2
    return {
        "means": means.clone(),
        "quats": quats,
        "scales": log_scale[:, None].repeat(1, 3),
        "opacities": torch.full((n,), math.log(opacity / (1.0 - opacity)), dtype=means.dtype, device=means.device),
        "sh0": rgb_to_sh0(colors)[:, None, :].clone(),
        "shN": torch.zeros(n, bases - 1, 3, dtype=means.dtype, device=means.device),
    }
