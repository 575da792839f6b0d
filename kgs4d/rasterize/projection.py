"""Stage 2: EWA projection of 3D Gaussians into pinhole cameras (gsplat's ``fully_fused_projection``).

World -> camera with the OpenCV viewmat, the perspective Jacobian with ``x/z`` and ``y/z`` clamped to 1.3 times
the half field of view (3D-GS / gsplat ``lim_x``, ``lim_y``), the 2D covariance ``J W Sigma W^T J^T`` plus the
``eps2d`` low-pass, its inverse (the conic), a screen-space radius and the culling rules of gsplat: outside
``[near_plane, far_plane]``, a non-positive determinant, a radius at most ``radius_clip``, or a box entirely
off-screen gives radius 0.
"""

from __future__ import annotations

import torch

__all__ = ["RADIUS_MODES", "fully_fused_projection", "persp_proj", "world_to_cam"]

RADIUS_MODES = ("3sigma", "opacity")
"""``"3sigma"``: box of the 3-sigma ellipse (3D-GS); ``"opacity"``: gsplat >= 1.5's box of
``min(3.33, sqrt(2 ln(255 opacity)))`` sigma, Gaussians of opacity < 1/255 culled."""

_ALPHA_THRESHOLD = 1.0 / 255.0
_MAX_RADIUS = float(2**30)


def world_to_cam(
    means: torch.Tensor, covars: torch.Tensor, viewmats: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Transform means and covariances into every camera.

    Args:
        means: world positions, [..., N, 3].
        covars: world covariances, [..., N, 3, 3].
        viewmats: world-to-camera transforms, [..., C, 4, 4].

    Returns:
        ``(means_c [..., C, N, 3], covars_c [..., C, N, 3, 3])``.
    """
    rot = viewmats[..., :3, :3]
    trans = viewmats[..., :3, 3]
    means_c = torch.einsum("...cij,...nj->...cni", rot, means) + trans[..., :, None, :]
    covars_c = torch.einsum("...cij,...njk,...clk->...cnil", rot, covars, rot)
    return means_c, covars_c


def persp_proj(
    means_c: torch.Tensor, covars_c: torch.Tensor, Ks: torch.Tensor, width: int, height: int, z_safe: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pinhole projection of camera-space Gaussians with the clamped EWA Jacobian.

    Args:
        means_c: camera-space means, [..., C, N, 3].
        covars_c: camera-space covariances, [..., C, N, 3, 3].
        Ks: intrinsics, [..., C, 3, 3].
        width: image width W.
        height: image height H.
        z_safe: depths with culled entries replaced by 1 (keeps gradients finite), [..., C, N].

    Returns:
        ``(means2d [..., C, N, 2], covars2d [..., C, N, 2, 2])`` before the low-pass.
    """
    fx, fy = Ks[..., 0, 0, None], Ks[..., 1, 1, None]
    cx, cy = Ks[..., 0, 2, None], Ks[..., 1, 2, None]
    x, y = means_c[..., 0], means_c[..., 1]
    tan_fovx, tan_fovy = 0.5 * width / fx, 0.5 * height / fy
    lim_x_pos, lim_x_neg = (width - cx) / fx + 0.3 * tan_fovx, cx / fx + 0.3 * tan_fovx
    lim_y_pos, lim_y_neg = (height - cy) / fy + 0.3 * tan_fovy, cy / fy + 0.3 * tan_fovy
    rz = 1.0 / z_safe
    tx = z_safe * torch.minimum(lim_x_pos, torch.maximum(-lim_x_neg, x * rz))
    ty = z_safe * torch.minimum(lim_y_pos, torch.maximum(-lim_y_neg, y * rz))
    zero = torch.zeros_like(rz)
    jac = torch.stack(
        [
            torch.stack([fx * rz, zero, -fx * tx * rz * rz], dim=-1),
            torch.stack([zero, fy * rz, -fy * ty * rz * rz], dim=-1),
        ],
        dim=-2,
    )
    covars2d = jac @ covars_c @ jac.transpose(-1, -2)
    means2d = torch.stack([fx * x * rz + cx, fy * y * rz + cy], dim=-1)
    return means2d, covars2d


def _radii(
    covars2d: torch.Tensor, opacities: torch.Tensor | None, radius_mode: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """Half-widths of the axis-aligned box of each 2D Gaussian (not differentiable) and an extra validity mask."""
    var = torch.stack([covars2d[..., 0, 0], covars2d[..., 1, 1]], dim=-1).detach()
    extend = torch.full_like(var[..., 0], 3.33 if radius_mode == "opacity" else 3.0)
    valid = torch.ones_like(extend, dtype=torch.bool)
    if radius_mode == "opacity" and opacities is not None:
        op = opacities.detach()
        valid = op >= _ALPHA_THRESHOLD
        extend = torch.minimum(extend, torch.sqrt(2.0 * torch.log(op.clamp_min(_ALPHA_THRESHOLD) / _ALPHA_THRESHOLD)))
    radii = torch.ceil(extend[..., None] * torch.sqrt(var.clamp_min(0.0)))
    return torch.nan_to_num(radii, nan=0.0, posinf=_MAX_RADIUS).clamp_max(_MAX_RADIUS), valid


def fully_fused_projection(
    means: torch.Tensor,
    covars: torch.Tensor,
    viewmats: torch.Tensor,
    Ks: torch.Tensor,
    width: int,
    height: int,
    eps2d: float = 0.3,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    radius_clip: float = 0.0,
    calc_compensations: bool = False,
    opacities: torch.Tensor | None = None,
    radius_mode: str = "3sigma",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Project 3D Gaussians into C pinhole cameras (EWA splatting).

    Args:
        means: world positions, [..., N, 3].
        covars: world covariances, [..., N, 3, 3].
        viewmats: world-to-camera transforms in OpenCV axes, [..., C, 4, 4].
        Ks: intrinsics with pixel centres at ``i + 0.5``, [..., C, 3, 3].
        width: image width W.
        height: image height H.
        eps2d: pixels^2 added to the diagonal of the 2D covariance.
        near_plane: Gaussians with a smaller depth are culled.
        far_plane: Gaussians with a larger depth are culled.
        radius_clip: Gaussians whose radii are both at most this are culled.
        calc_compensations: also return ``sqrt(det(cov2d) / det(cov2d + eps2d))`` (antialiased mode).
        opacities: per-camera opacities [..., C, N], used by ``radius_mode="opacity"`` (compensated ones in
            antialiased mode).
        radius_mode: one of :data:`RADIUS_MODES`.

    Returns:
        ``(radii [..., C, N, 2] int32, means2d [..., C, N, 2], depths [..., C, N], conics [..., C, N, 3],
        compensations [..., C, N] or None)``; culled Gaussians have radii 0.
    """
    means_c, covars_c = world_to_cam(means, covars, viewmats)
    depths = means_c[..., 2]
    valid = (depths >= near_plane) & (depths <= far_plane)
    z_safe = torch.where(valid, depths, torch.ones_like(depths))
    means2d, covars2d = persp_proj(means_c, covars_c, Ks, width, height, z_safe)
    a, b, d = covars2d[..., 0, 0], covars2d[..., 0, 1], covars2d[..., 1, 1]
    det_orig = a * d - b * b
    a, d = a + eps2d, d + eps2d
    det = a * d - b * b
    valid = valid & (det > 0)
    det_safe = torch.where(valid, det, torch.ones_like(det))
    conics = torch.stack([d / det_safe, -b / det_safe, a / det_safe], dim=-1)
    compensations = None
    if calc_compensations:
        ratio = torch.where(valid, det_orig / det_safe, torch.ones_like(det))
        compensations = torch.sqrt(ratio.clamp_min(1e-30))
        if opacities is not None:
            opacities = opacities * compensations
    blurred = torch.stack([torch.stack([a, b], -1), torch.stack([b, d], -1)], dim=-2)
    radii, valid_op = _radii(blurred, opacities, radius_mode)
    valid = valid & valid_op & ((radii[..., 0] > radius_clip) | (radii[..., 1] > radius_clip))
    m2d = means2d.detach()
    onscreen = (m2d[..., 0] + radii[..., 0] > 0) & (m2d[..., 0] - radii[..., 0] < width)
    onscreen &= (m2d[..., 1] + radii[..., 1] > 0) & (m2d[..., 1] - radii[..., 1] < height)
    radii = torch.where((valid & onscreen)[..., None], radii, torch.zeros_like(radii)).to(torch.int32)
    return radii, means2d, depths, conics, compensations
