"""Stage 3: view-dependent colour from real spherical harmonics of degree 0 to 3 (3D-GS constants)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["sh_colors", "spherical_harmonics"]

_C0 = 0.28209479177387814
_C1 = 0.4886025119029199
_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def _sh_basis(degree: int, dirs: torch.Tensor) -> list[torch.Tensor]:
    """The ``(degree + 1)^2`` real SH basis functions at unit directions [..., 3], each [...]."""
    x, y, z = dirs.unbind(-1)
    basis = [torch.full_like(x, _C0)]
    if degree > 0:
        basis += [-_C1 * y, _C1 * z, -_C1 * x]
    if degree > 1:
        xx, yy, zz = x * x, y * y, z * z
        basis += [
            _C2[0] * x * y,
            _C2[1] * y * z,
            _C2[2] * (2.0 * zz - xx - yy),
            _C2[3] * x * z,
            _C2[4] * (xx - yy),
        ]
    if degree > 2:
        basis += [
            _C3[0] * y * (3.0 * xx - yy),
            _C3[1] * x * y * z,
            _C3[2] * y * (4.0 * zz - xx - yy),
            _C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
            _C3[4] * x * (4.0 * zz - xx - yy),
            _C3[5] * z * (xx - yy),
            _C3[6] * x * (xx - 3.0 * yy),
        ]
    return basis


def spherical_harmonics(degrees_to_use: int, dirs: torch.Tensor, coeffs: torch.Tensor) -> torch.Tensor:
    """Evaluate real spherical harmonics (gsplat's ``spherical_harmonics``, without the +0.5 offset).

    Args:
        degrees_to_use: SH degree 0..3; only the first ``(degrees_to_use + 1)^2`` coefficients are used.
        dirs: view directions (normalised here), [..., 3].
        coeffs: SH coefficients, [..., K, D] with ``K >= (degrees_to_use + 1)^2``.

    Returns:
        Colours, [..., D].
    """
    basis = torch.stack(_sh_basis(degrees_to_use, F.normalize(dirs, p=2, dim=-1)), dim=-1)
    n_bases = basis.shape[-1]
    return (basis[..., None] * coeffs[..., :n_bases, :]).sum(dim=-2)


def sh_colors(sh_degree: int, coeffs: torch.Tensor, means: torch.Tensor, viewmats: torch.Tensor) -> torch.Tensor:
    """Per-camera colours from SH coefficients, like gsplat: ``clamp_min(SH(dir) + 0.5, 0)``.

    The view direction is ``mean - camera centre``, the centre read from the inverse viewmat.

    Args:
        sh_degree: degree 0..3.
        coeffs: SH coefficients, [..., N, K, 3] or per camera [..., C, N, K, 3].
        means: world positions, [..., N, 3].
        viewmats: world-to-camera transforms, [..., C, 4, 4].

    Returns:
        Colours, [..., C, N, 3].
    """
    campos = torch.linalg.inv(viewmats)[..., :3, 3]
    dirs = means[..., None, :, :] - campos[..., :, None, :]
    if coeffs.dim() == means.dim() + 1:
        coeffs = coeffs[..., None, :, :, :]
    return torch.clamp_min(spherical_harmonics(sh_degree, dirs, coeffs) + 0.5, 0.0)
