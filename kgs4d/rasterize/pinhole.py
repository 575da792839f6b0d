"""Rasterize into Kornia :class:`~kornia.geometry.camera.PinholeCamera` batches (via :mod:`kgs4d.camera`)."""

from __future__ import annotations

from typing import Any

import torch
from kornia.geometry.camera import PinholeCamera

from kgs4d.camera import from_pinhole_camera
from kgs4d.rasterize.rasterization import rasterization

__all__ = ["rasterize_pinhole"]


def rasterize_pinhole(
    camera: PinholeCamera,
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    **kwargs: Any,
) -> tuple[torch.Tensor, torch.Tensor, dict[str, Any]]:
    """:func:`~kgs4d.rasterize.rasterization` for a batch of C Kornia pinhole cameras of one image size.

    Args:
        camera: C cameras (OpenCV extrinsics, intrinsics in the ``i + 0.5`` pixel-centre convention).
        means: centres, [N, 3].
        quats: wxyz quaternions, [N, 4].
        scales: standard deviations, [N, 3].
        opacities: opacities, [N].
        colors: colours [N, D] (or SH coefficients with ``sh_degree``).
        **kwargs: keyword options of :func:`~kgs4d.rasterize.rasterization`.

    Returns:
        ``(render_colors [C, H, W, D], render_alphas [C, H, W, 1], meta)``.
    """
    viewmats, Ks, width, height = from_pinhole_camera(camera)
    return rasterization(means, quats, scales, opacities, colors, viewmats, Ks, width, height, **kwargs)
