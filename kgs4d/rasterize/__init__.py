"""The pure-torch EWA splatter, staged like gsplat: covariance, projection, SH, tiling, compositing.

:func:`rasterization` has gsplat's signature and return triple, so ``gsplat.rasterization`` can be passed in its
place wherever a model takes a :class:`RasterizeFn`.
"""

from __future__ import annotations

from kgs4d.rasterize.compositing import rasterize_to_pixels
from kgs4d.rasterize.covariance import quat_scale_to_covar_preci
from kgs4d.rasterize.pinhole import rasterize_pinhole
from kgs4d.rasterize.projection import fully_fused_projection, persp_proj, world_to_cam
from kgs4d.rasterize.rasterization import RasterizeFn, rasterization
from kgs4d.rasterize.spherical_harmonics import sh_colors, spherical_harmonics
from kgs4d.rasterize.tiling import isect_offset_encode, isect_tiles

__all__ = [
    "RasterizeFn",
    "fully_fused_projection",
    "isect_offset_encode",
    "isect_tiles",
    "persp_proj",
    "quat_scale_to_covar_preci",
    "rasterization",
    "rasterize_pinhole",
    "rasterize_to_pixels",
    "sh_colors",
    "spherical_harmonics",
    "world_to_cam",
]
