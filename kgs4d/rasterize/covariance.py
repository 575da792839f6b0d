"""Stage 1: 3D covariances (and precisions) of Gaussians from wxyz quaternions and standard deviations."""

from __future__ import annotations

import torch
from kornia.geometry.conversions import quaternion_to_rotation_matrix

__all__ = ["quat_scale_to_covar_preci"]


def _triu(mats: torch.Tensor) -> torch.Tensor:
    """Upper triangle ``(xx, xy, xz, yy, yz, zz)`` of symmetric matrices [..., 3, 3] -> [..., 6]."""
    return torch.stack(
        [mats[..., 0, 0], mats[..., 0, 1], mats[..., 0, 2], mats[..., 1, 1], mats[..., 1, 2], mats[..., 2, 2]], dim=-1
    )


def quat_scale_to_covar_preci(
    quats: torch.Tensor,
    scales: torch.Tensor,
    compute_covar: bool = True,
    compute_preci: bool = False,
    triu: bool = False,
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """Build ``R S S^T R^T`` (covariance) and ``R S^-1 S^-1 R^T`` (precision) of each Gaussian.

    The rotation comes from Kornia's :func:`~kornia.geometry.conversions.quaternion_to_rotation_matrix`, which
    takes wxyz quaternions and normalises them, so ``quats`` need not be unit.

    Args:
        quats: wxyz quaternions, [..., 4].
        scales: standard deviations along the local axes (activated, not log), [..., 3].
        compute_covar: whether to return the covariance.
        compute_preci: whether to return the precision (inverse covariance).
        triu: return the upper triangles [..., 6] instead of full matrices [..., 3, 3].

    Returns:
        ``(covars, precis)``, each [..., 3, 3] (or [..., 6] with ``triu``) or ``None`` when not asked for.
    """
    rot = quaternion_to_rotation_matrix(quats)
    covars = precis = None
    if compute_covar:
        m = rot * scales[..., None, :]
        covars = m @ m.transpose(-1, -2)
        if triu:
            covars = _triu(covars)
    if compute_preci:
        m = rot / scales[..., None, :]
        precis = m @ m.transpose(-1, -2)
        if triu:
            precis = _triu(precis)
    return covars, precis
