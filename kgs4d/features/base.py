"""The interface every deformation field implements: canonical Gaussians and a time in, deformed Gaussians out."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

__all__ = ["DeformationField", "DeformedGaussians"]


class DeformedGaussians(NamedTuple):
    """Gaussians at one time (or several), in the raw parameter space of :mod:`kgs4d.gaussians`.

    Attributes:
        means: centres, [..., N, 3].
        quats: wxyz quaternions (unnormalised, like the canonical ones), [..., N, 4].
        scales: log standard deviations, [..., N, 3].
    """

    means: torch.Tensor
    quats: torch.Tensor
    scales: torch.Tensor


class DeformationField(nn.Module):
    """Base class of deformation fields: maps canonical Gaussians and a time to Gaussians at that time.

    Subclasses implement :meth:`deform`; opacity and colour stay canonical. Times lie in [0, 1].
    """

    def deform(
        self, means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, t: torch.Tensor
    ) -> DeformedGaussians:
        """Deform N canonical Gaussians, each at its own time.

        Args:
            means: canonical centres, [N, 3].
            quats: canonical wxyz quaternions, [N, 4].
            scales: canonical log standard deviations, [N, 3].
            t: times in [0, 1], [N, 1].

        Returns:
            The deformed Gaussians, each tensor with N rows.
        """
        raise NotImplementedError

    def forward(
        self, means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, t: float | torch.Tensor
    ) -> DeformedGaussians:
        """Deform all Gaussians to one time.

        Args:
            means: canonical centres, [N, 3].
            quats: canonical wxyz quaternions, [N, 4].
            scales: canonical log standard deviations, [N, 3].
            t: one time in [0, 1]: a float or a tensor of one element.

        Returns:
            The Gaussians at time ``t``: means [N, 3], quats [N, 4], scales [N, 3].
        """
        times = torch.as_tensor(t, dtype=means.dtype, device=means.device).reshape(1, 1).expand(means.shape[0], 1)
        return self.deform(means, quats, scales, times)

    def forward_times(
        self, means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, times: torch.Tensor
    ) -> DeformedGaussians:
        """Deform all Gaussians to T times in one batched call.

        Args:
            means: canonical centres, [N, 3].
            quats: canonical wxyz quaternions, [N, 4].
            scales: canonical log standard deviations, [N, 3].
            times: times in [0, 1], [T].

        Returns:
            The Gaussians at each time: means [T, N, 3], quats [T, N, 4], scales [T, N, 3].
        """
        n, nt = means.shape[0], times.shape[0]
        tt = times.to(means).reshape(nt, 1, 1).expand(nt, n, 1).reshape(nt * n, 1)
        out = self.deform(means.repeat(nt, 1), quats.repeat(nt, 1), scales.repeat(nt, 1), tt)
        return DeformedGaussians(*(x.reshape(nt, n, x.shape[-1]) for x in out))

    def regularization(self) -> torch.Tensor:
        """Return the field's own regulariser (already weighted), a scalar; zero by default."""
        return next(self.parameters(), torch.zeros(())).new_zeros(())

    @property
    def num_parameters(self) -> int:
        """The number of learned scalars."""
        return sum(p.numel() for p in self.parameters())

    @property
    def nbytes(self) -> int:
        """Storage of the learned parameters and buffers in bytes."""
        return sum(p.numel() * p.element_size() for p in self.parameters()) + sum(
            b.numel() * b.element_size() for b in self.buffers()
        )
