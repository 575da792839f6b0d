"""Scene bounds as a module buffer, and the map of positions into [-1, 1]^3 that encoders sample in."""

from __future__ import annotations

import torch
from kornia.core.check import KORNIA_CHECK_SHAPE
from torch import nn

__all__ = ["DEFAULT_BOUND", "SceneBounds", "normalize_points"]

DEFAULT_BOUND = 1.6
"""Half side of the default box [-1.6, 1.6]^3 (4D-GS's ``bounds`` for D-NeRF)."""


def normalize_points(points: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """Map ``lower`` to -1 and ``upper`` to +1 per axis (points outside the box fall outside [-1, 1]).

    Args:
        points: positions, [..., 3].
        lower: the box's minimum corner, [3].
        upper: the box's maximum corner, [3].

    Returns:
        Normalised positions, [..., 3].
    """
    return (points - lower) * (2.0 / (upper - lower)) - 1.0


class SceneBounds(nn.Module):
    """Axis-aligned scene box held as buffers ``lower`` and ``upper`` ([3] each), updated by :meth:`set_bounds`.

    Args:
        bounds: ``(lower [3], upper [3])``, or None for [-1.6, 1.6]^3.
    """

    lower: torch.Tensor
    upper: torch.Tensor

    def __init__(self, bounds: tuple[torch.Tensor, torch.Tensor] | None = None) -> None:
        super().__init__()
        self.register_buffer("lower", torch.full((3,), -DEFAULT_BOUND))
        self.register_buffer("upper", torch.full((3,), DEFAULT_BOUND))
        if bounds is not None:
            self.set_bounds(*bounds)

    def set_bounds(self, lower: torch.Tensor, upper: torch.Tensor) -> None:
        """Replace the box in place (dtype and device of the buffers are kept).

        Args:
            lower: minimum corner, [3].
            upper: maximum corner, [3]; must exceed ``lower`` on every axis.

        Raises:
            ShapeError: a corner is not [3].
            ValueError: ``upper <= lower`` on some axis.
        """
        lower, upper = torch.as_tensor(lower), torch.as_tensor(upper)
        KORNIA_CHECK_SHAPE(lower, ["3"], msg="SceneBounds.set_bounds: lower must be [3]")
        KORNIA_CHECK_SHAPE(upper, ["3"], msg="SceneBounds.set_bounds: upper must be [3]")
        if not bool((upper > lower).all()):
            raise ValueError(f"SceneBounds.set_bounds: upper {upper.tolist()} must exceed lower {lower.tolist()}")
        self.lower.copy_(lower.detach())
        self.upper.copy_(upper.detach())

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """Normalise ``points`` [..., 3] into the box's [-1, 1]^3."""
        return normalize_points(points, self.lower.to(points), self.upper.to(points))
