"""The pure-torch EWA splatter, staged like gsplat: covariance, projection, SH, tiling, compositing."""

from __future__ import annotations

__all__: list[str] = []
