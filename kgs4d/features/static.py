"""The static field of 3D-GS: no deformation, no parameters."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from kgs4d.features._checks import check_deform_inputs
from kgs4d.features.base import DeformationField, DeformedGaussians

__all__ = ["StaticConfig", "StaticField"]


@dataclass(frozen=True)
class StaticConfig:
    """The static field has no options."""


class StaticField(DeformationField):
    """Identity at every time: the canonical Gaussians are returned unchanged (3D-GS baseline).

    Args:
        config: unused, for a uniform constructor.
    """

    def __init__(self, config: StaticConfig = StaticConfig()) -> None:
        super().__init__()
        self.config = config

    def deform(
        self, means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, t: torch.Tensor
    ) -> DeformedGaussians:
        check_deform_inputs(self, means, quats, scales, t)
        return DeformedGaussians(means, quats, scales)
