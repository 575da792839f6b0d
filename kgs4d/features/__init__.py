"""Deformation fields: the hybrid feature-enhanced field and the fields it is compared with."""

from __future__ import annotations

from kgs4d.features.base import DeformationField, DeformedGaussians

__all__ = ["DeformationField", "DeformedGaussians"]
