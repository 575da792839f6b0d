"""Export: Gaussians (canonical or at any time) to the 3D-GS PLY layout, and the full model to one file."""

from __future__ import annotations

from kgs4d.export.model_file import ModelFile, gaussians_at, load_model, read_model, save_model
from kgs4d.export.ply import gaussian_ply_properties, read_gaussian_ply, write_gaussian_ply

__all__ = [
    "ModelFile",
    "gaussian_ply_properties",
    "gaussians_at",
    "load_model",
    "read_gaussian_ply",
    "read_model",
    "save_model",
    "write_gaussian_ply",
]
