"""Initial points by space carving: random points in the bounds that the training masks see as foreground."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from kgs4d.data import Frame, PointCloud, frame_pixels

__all__ = ["carve_points"]


def _project(points: torch.Tensor, frame: Frame) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    vm, K = frame.viewmat.float(), frame.K.float()
    pc = points @ vm[:3, :3].T + vm[:3, 3]
    z = pc[:, 2]
    uv = (pc[:, :2] / z.clamp_min(1e-6)[:, None]) @ K[:2, :2].T + K[:2, 2]
    col, row = torch.floor(uv[:, 0]).long(), torch.floor(uv[:, 1]).long()
    inside = (z > 1e-3) & (col >= 0) & (col < frame.width) & (row >= 0) & (row < frame.height)
    return inside, row.clamp(0, frame.height - 1), col.clamp(0, frame.width - 1)


def carve_points(
    frames: Sequence[Frame],
    bounds: tuple[torch.Tensor, torch.Tensor],
    n: int,
    generator: torch.Generator,
    min_fraction: float = 0.3,
    oversample: int = 40,
    max_views: int = 60,
) -> PointCloud | None:
    """Draw points in the bounds that fall on the foreground (alpha > 0.5) of enough training views.

    A candidate is kept when it is foreground in at least ``min_fraction`` of the views that see it (a loose
    visual hull: moving parts are foreground in only some views). Its colour is the mean colour of those pixels.

    Args:
        frames: training frames with RGBA images.
        bounds: the box to draw candidates in, ``(min [3], max [3])``.
        n: number of points wanted.
        generator: random generator.
        min_fraction: smallest foreground fraction of a kept candidate.
        oversample: candidates drawn per wanted point.
        max_views: most views used (evenly spaced).

    Returns:
        Up to ``n`` points, or ``None`` when the frames have no alpha or fewer than 2 points survive.
    """
    if n < 1:
        raise ValueError(f"carve_points: n must be >= 1, got {n}")
    step = max(1, len(frames) // max_views)
    views = list(frames)[::step]
    pixels = [np.asarray(frame_pixels(f)) for f in views]
    if not pixels or any(p.shape[-1] != 4 for p in pixels):
        return None
    lo, hi = bounds[0].float().cpu(), bounds[1].float().cpu()
    cand = lo + (hi - lo) * torch.rand(n * oversample, 3, generator=generator)
    seen = torch.zeros(cand.shape[0])
    fg = torch.zeros(cand.shape[0])
    color = torch.zeros(cand.shape[0], 3)
    for f, px in zip(views, pixels, strict=True):
        inside, row, col = _project(cand, f)
        rgba = torch.from_numpy(px[row.numpy(), col.numpy()].astype(np.float32) / 255.0)
        hit = inside & (rgba[:, 3] > 0.5)
        seen += inside.float()
        fg += hit.float()
        color += rgba[:, :3] * hit[:, None].float()
    keep = torch.where((fg >= min_fraction * seen.clamp_min(1)) & (fg > 0))[0]
    if keep.shape[0] < 2:
        return None
    keep = keep[torch.randperm(keep.shape[0], generator=generator)[:n]].sort().values
    return PointCloud(points=cand[keep], colors=(color[keep] / fg[keep, None]).clamp(0, 1))
