"""A dense, naive splatter with gsplat's ``rasterization`` signature: a test double for the trainer's tests.

Every Gaussian is evaluated at every pixel (EWA projection, depth sort, front-to-back compositing); colours use the
DC SH term only. Small scenes only.
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import quaternion_to_rotation_matrix

from kgs4d.camera import pixel_centers
from kgs4d.gaussians import SH_C0


def fake_rasterization(
    means, quats, scales, opacities, colors, viewmats, Ks, width, height,
    *, sh_degree=None, backgrounds=None, render_mode="RGB", near_plane=0.01, far_plane=1e10, eps2d=0.3, **_,
):  # fmt: skip
    batch = means.shape[:-2]
    n, c = means.shape[-2], viewmats.shape[-3]
    b = int(torch.tensor(batch).prod().item()) if batch else 1
    means, quats, scales = means.reshape(b, n, 3), quats.reshape(b, n, 4), scales.reshape(b, n, 3)
    opacities = opacities.reshape(b, n)
    colors = colors.reshape(b, n, *colors.shape[-2:])
    viewmats, Ks = viewmats.reshape(b, c, 4, 4), Ks.reshape(b, c, 3, 3)
    rgb = (SH_C0 * colors[..., 0, :] + 0.5).clamp_min(0.0) if sh_degree is not None else colors
    rot = quaternion_to_rotation_matrix(quats)
    cov3d = rot @ torch.diag_embed(scales**2) @ rot.transpose(-1, -2)  # [B, N, 3, 3]
    R, t = viewmats[..., :3, :3], viewmats[..., :3, 3]
    pc = torch.einsum("bcij,bnj->bcni", R, means) + t[:, :, None]  # [B, C, N, 3]
    x, y, z = pc.unbind(-1)
    zc = z.clamp_min(1e-6)
    fx, fy = Ks[..., 0, 0][..., None], Ks[..., 1, 1][..., None]
    cx, cy = Ks[..., 0, 2][..., None], Ks[..., 1, 2][..., None]
    means2d_out = torch.stack([fx * x / zc + cx, fy * y / zc + cy], dim=-1).reshape(*batch, c, n, 2)
    means2d = means2d_out.reshape(b, c, n, 2)  # a view: gradients reach the tensor returned in meta
    zero = torch.zeros_like(zc)
    J = torch.stack(
        [torch.stack([fx / zc, zero, -fx * x / zc**2], -1), torch.stack([zero, fy / zc, -fy * y / zc**2], -1)], -2
    )
    JW = J @ R[:, :, None]
    cov2d = JW @ cov3d[:, None] @ JW.transpose(-1, -2) + eps2d * torch.eye(2, dtype=means.dtype)
    conic = torch.linalg.inv(cov2d)
    valid = (z > near_plane) & (z < far_plane)
    eig = torch.linalg.eigvalsh(cov2d).amax(-1)
    radius = torch.ceil(3.0 * eig.sqrt()).detach()
    radii = torch.where(valid, radius, torch.zeros_like(radius)).to(torch.int32)[..., None].expand(*radius.shape, 2)
    pix = pixel_centers(height, width, device=means.device, dtype=means.dtype).reshape(-1, 2)  # [P, 2]
    d = pix[None, None, None] - means2d[..., None, :]  # [B, C, N, P, 2]
    power = -0.5 * torch.einsum("bcnpi,bcnij,bcnpj->bcnp", d, conic, d)
    alpha = (opacities[:, None, :, None] * torch.exp(power)).clamp_max(0.99)
    alpha = alpha * valid[..., None] * (alpha >= 1.0 / 255.0)
    order = torch.argsort(z.detach(), dim=-1)  # [B, C, N]
    alpha = torch.gather(alpha, 2, order[..., None].expand_as(alpha))
    col = torch.gather(rgb[:, None].expand(b, c, n, 3), 2, order[..., None].expand(b, c, n, 3))
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :, :1]), 1.0 - alpha[:, :, :-1]], dim=2), dim=2)
    w = trans * alpha  # [B, C, N, P]
    img = torch.einsum("bcnp,bcnd->bcpd", w, col)
    acc = w.sum(dim=2)[..., None]
    if backgrounds is not None:
        img = img + (1.0 - acc) * backgrounds.reshape(b, c, 1, -1)
    img = img.reshape(*batch, c, height, width, 3)
    acc = acc.reshape(*batch, c, height, width, 1)
    meta = {
        "means2d": means2d_out,
        "radii": radii.reshape(*batch, c, n, 2),
        "depths": z.reshape(*batch, c, n),
        "conics": conic.reshape(*batch, c, n, 2, 2),
        "width": width,
        "height": height,
        "n_cameras": c,
    }
    return img, acc, meta
