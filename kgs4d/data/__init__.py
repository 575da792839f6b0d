"""Scenes in, Gaussians out: one frame model, dataset loaders, initialisation and the built-in scene."""

from __future__ import annotations

__all__: list[str] = []
