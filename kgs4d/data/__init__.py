"""Scenes in, Gaussians out: one frame model, dataset loaders, initialisation and the built-in scene."""

from __future__ import annotations

from kgs4d.data.frame import Background, Frame, PointCloud, Scene, background_color, frame_pixels, frame_rgb
from kgs4d.data.images import read_image

__all__ = [
    "Background",
    "Frame",
    "PointCloud",
    "Scene",
    "background_color",
    "frame_pixels",
    "frame_rgb",
    "read_image",
]
